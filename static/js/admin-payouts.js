// The overview's "Review and pay" card: previews what would be sent to MTurk and Prolific
// and, after a confirmation, sends it (POST /api/admin/payouts with the session's CSRF
// token), then shows each call's outcome.
import { adminCall } from "./admin-api.js";

const preview = document.getElementById("payouts-preview");
const send = document.getElementById("payouts-send");
const result = document.getElementById("payouts-result");
const error = document.getElementById("payouts-error");
const table = document.getElementById("payouts-table");


function counts(body) {
  const parts = Object.entries(body.counts).map(([state, n]) => `${n} ${state.replace("_", " ")}`);
  return parts.length ? parts.join(", ") : "no reviewed participant";
}

function render(body) {
  const rows = table.tBodies[0];
  rows.replaceChildren();
  for (const call of body.calls) {
    const tr = document.createElement("tr");
    tr.dataset.state = call.state;
    const cells = [
      call.participant_id.slice(0, 8), call.platform, call.mode, call.action,
      call.worker_id, call.amount || "", call.state.replace("_", " "), call.note || "",
    ];
    for (const text of cells) {
      const td = document.createElement("td");
      td.textContent = text;
      tr.append(td);
    }
    if (call.state === "failed" || call.state === "pending") tr.className = "error";
    rows.append(tr);
  }
  table.hidden = body.calls.length === 0;
}

async function run(sending) {
  error.hidden = true;
  preview.disabled = send.disabled = true;
  result.textContent = sending ? "Sending…" : "";
  try {
    const body = await adminCall("POST", "/api/admin/payouts", { send: sending });
    render(body);
    result.textContent = sending ? `Done: ${counts(body)}.` : `Would send: ${counts(body)}.`;
    return body;
  } catch (exc) {
    result.textContent = "";
    error.textContent = `Not sent: ${exc.message}`;
    error.hidden = false;
    return null;
  } finally {
    preview.disabled = send.disabled = false;
  }
}

preview.addEventListener("click", () => run(false));
send.addEventListener("click", async () => {
  const plan = await run(false);
  if (!plan) return;
  const waiting = plan.calls.filter((c) => c.state === "to_send" || c.state === "retry");
  const money = waiting
    .filter((c) => c.action === "bonus")
    .reduce((sum, c) => sum + Number(c.amount), 0);
  const question = waiting.length
    ? `Send ${waiting.length} call(s) to the platforms now, bonuses totalling ${money.toFixed(2)}? ` +
      "Approvals, rejections and bonuses cannot be undone."
    : "Nothing is waiting to be sent. Run anyway?";
  if (window.confirm(question)) await run(true);
});
