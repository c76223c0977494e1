// The participants list's bulk review: select rows (or every participant the filter
// matches), choose a decision, see what it pays (the server's dry run: its bonus rule,
// its totals) in a confirmation, and only then store and send it through the admin API.
import { adminCall as call } from "./admin-api.js";

const bar = document.getElementById("bulk");
const MAX_PER_PAGE = 200;

if (bar) {
  const form = document.getElementById("bulk-form");
  const count = document.getElementById("bulk-count");
  const submit = document.getElementById("bulk-review");
  const error = document.getElementById("bulk-error");
  const done = document.getElementById("bulk-done");
  const all = document.getElementById("bulk-select-all");
  const dialog = document.getElementById("bulk-confirm");
  const boxes = () => [...document.querySelectorAll("input.bulk-select")];
  // The selection: ids of the rows ticked, or of every participant the filter matches.
  let selected = new Set();

  function show() {
    count.textContent = String(selected.size);
    submit.disabled = selected.size === 0;
    const shown = boxes();
    for (const box of shown) box.checked = selected.has(box.value);
    all.checked = shown.length > 0 && shown.every((box) => box.checked);
    all.indeterminate = !all.checked && shown.some((box) => box.checked);
  }

  function fail(message) {
    error.textContent = message;
    error.hidden = false;
  }

  for (const box of boxes()) {
    box.addEventListener("change", () => {
      if (box.checked) selected.add(box.value);
      else selected.delete(box.value);
      show();
    });
  }
  all.addEventListener("change", () => {
    for (const box of boxes()) {
      if (all.checked) selected.add(box.value);
      else selected.delete(box.value);
    }
    show();
  });
  document.getElementById("bulk-none").addEventListener("click", () => {
    selected = new Set();
    show();
  });
  const matching = document.getElementById("bulk-all-matching");
  if (matching) {
    matching.addEventListener("click", async () => {
      error.hidden = true;
      const total = Number(bar.dataset.total);
      if (total > Number(bar.dataset.max)) {
        fail(`At most ${bar.dataset.max} participants are reviewed at once; narrow the filter.`);
        return;
      }
      try {
        const ids = new Set();
        for (let page = 1; ; page += 1) {
          const answer = await call(
            "GET",
            `/api/admin/participants?${bar.dataset.query}&page=${page}&per_page=${MAX_PER_PAGE}`,
          );
          for (const item of answer.items) ids.add(item.id);
          if (page >= answer.pages) break;
        }
        selected = ids;
        show();
      } catch (exc) {
        fail(`Could not list the participants: ${exc.message}`);
      }
    });
  }

  function decision() {
    const reason = form.elements.reason.value.trim();
    const bonus = form.elements.bonus.value.trim();
    return {
      participant_ids: [...selected],
      decision: form.elements.decision.value,
      reason: reason || null,
      bonus: bonus === "" ? null : Number(bonus),
    };
  }

  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    error.hidden = true;
    done.hidden = true;
    const body = decision();
    let preview;
    try {
      preview = await call("POST", "/api/admin/review", { ...body, dry_run: true });
    } catch (exc) {
      fail(`Nothing stored: ${exc.message}`);
      return;
    }
    const totals = preview.totals;
    const unit = ` ${totals.currency}`;
    document.getElementById("bulk-confirm-text").textContent =
      `${body.decision === "approve" ? "Approve" : "Reject"} ${totals.participants} participant` +
      `${totals.participants === 1 ? "" : "s"}${body.reason ? ` (“${body.reason}”)` : ""}.`;
    document.getElementById("bulk-confirm-count").textContent = String(totals.participants);
    document.getElementById("bulk-confirm-reward").textContent = totals.reward + unit;
    document.getElementById("bulk-confirm-bonus").textContent = totals.bonus + unit;
    document.getElementById("bulk-confirm-total").textContent = totals.total + unit;
    const already = totals.participants - totals.to_pay;
    document.getElementById("bulk-confirm-note").textContent =
      body.decision === "approve" && already > 0
        ? `${already} of them already sent or paying nothing: not paid again.`
        : "";
    dialog.returnValue = "";
    dialog.showModal();
    dialog.addEventListener(
      "close",
      async () => {
        if (dialog.returnValue !== "send") return;
        try {
          const answer = await call("POST", "/api/admin/review", { ...body, send: true });
          const states = {};
          for (const result of answer.results) {
            for (const c of result.calls) states[c.state] = (states[c.state] || 0) + 1;
          }
          const calls = Object.entries(states).map(([state, n]) => `${n} ${state}`).join(", ");
          done.textContent =
            `Stored ${answer.results.length} decision${answer.results.length === 1 ? "" : "s"}; ` +
            `calls: ${calls || "none"}. Calls not sent are sent by the overview's payouts run.`;
          done.hidden = false;
          selected = new Set();
          show();
        } catch (exc) {
          fail(`Not sent: ${exc.message}`);
        }
      },
      { once: true },
    );
  });
  show();
}
