// The HITs page: lists an endpoint's HITs (GET /api/admin/hits), extends and expires one,
// and creates one after showing its cost (POST /api/admin/hits/quote, then a confirmation,
// then POST /api/admin/hits), all with the session cookie and its CSRF token.
import { adminCall as call } from "./admin-api.js";

const card = document.getElementById("hits");
const listEndpoint = document.getElementById("hits-list-endpoint");
const table = document.getElementById("hits-table");
const status = document.getElementById("hits-status");
const listError = document.getElementById("hits-error");
const form = document.getElementById("hit-create-form");
const quoteButton = document.getElementById("hit-quote");
const createButton = document.getElementById("hit-create-button");
const costLine = document.getElementById("hit-cost");
const createdLine = document.getElementById("hit-created");
const createError = document.getElementById("hit-error");

function show(element, text) {
  element.textContent = text;
  element.hidden = !text;
}

function cell(text) {
  const td = document.createElement("td");
  td.textContent = text === null || text === undefined ? "–" : String(text);
  return td;
}

function actions(hit) {
  const td = document.createElement("td");
  if (!hit.hit_id) return td;
  const more = document.createElement("input");
  Object.assign(more, { type: "number", min: "0", step: "1", value: "0", title: "assignments to add" });
  more.className = "hit-more";
  more.setAttribute("aria-label", `assignments to add to ${hit.hit_id}`);
  const hours = document.createElement("input");
  Object.assign(hours, { type: "number", min: "0", step: "any", value: "0", title: "hours to add" });
  hours.className = "hit-hours";
  hours.setAttribute("aria-label", `hours to add to ${hit.hit_id}`);
  const extend = document.createElement("button");
  extend.type = "button";
  extend.className = "hit-extend";
  extend.textContent = "Extend";
  extend.addEventListener("click", () =>
    change(hit, "extend", {
      sandbox: hit.sandbox,
      add_assignments: Number(more.value || 0),
      extend_hours: Number(hours.value || 0),
    }),
  );
  const expire = document.createElement("button");
  expire.type = "button";
  expire.className = "hit-expire";
  expire.textContent = "Expire";
  expire.addEventListener("click", () => {
    if (window.confirm(`Expire HIT ${hit.hit_id} now? Workers at work may still submit.`)) {
      change(hit, "expire", { sandbox: hit.sandbox });
    }
  });
  td.append(more, " + ", hours, " h ", extend, " ", expire);
  return td;
}

function render(body) {
  const rows = table.tBodies[0];
  rows.replaceChildren();
  for (const hit of body.hits) {
    const tr = document.createElement("tr");
    tr.dataset.hitId = hit.hit_id;
    const endpoint = (hit.sandbox ? "sandbox" : "live") + (hit.recorded ? "" : " *");
    const expiration = hit.expiration ? hit.expiration.slice(0, 16).replace("T", " ") : null;
    tr.append(
      cell(hit.hit_id), cell(hit.title), cell(hit.status), cell(hit.available),
      cell(hit.pending), cell(hit.completed), cell(expiration), cell(endpoint), actions(hit),
    );
    tr.cells[2].className = "hit-status";
    if (hit.error) tr.className = "error";
    rows.append(tr);
  }
  table.hidden = body.hits.length === 0;
  const where = body.sandbox ? "sandbox" : "live";
  status.textContent = `${body.hits.length} HIT(s) on MTurk's ${where} endpoint.`;
  show(listError, body.error || "");
}

async function load() {
  show(listError, "");
  try {
    render(await call("GET", `/api/admin/hits?sandbox=${listEndpoint.value}`));
  } catch (exc) {
    show(listError, `Not listed: ${exc.message}`);
  }
}

async function change(hit, what, body) {
  show(listError, "");
  try {
    const changed = await call("POST", `/api/admin/hits/${encodeURIComponent(hit.hit_id)}/${what}`, body);
    status.textContent = `HIT ${changed.hit_id}: ${changed.status}, ${changed.available} available, expires ${changed.expiration}.`;
    await load();
  } catch (exc) {
    show(listError, `Not done: ${exc.message}`);
  }
}

function request() {
  const data = new FormData(form);
  const body = {
    sandbox: data.get("sandbox") === "true",
    reward: data.get("reward"),
    assignments: Number(data.get("assignments")),
    lifetime_hours: Number(data.get("lifetime_hours")),
    duration_minutes: Number(data.get("duration_minutes")),
    min_approval_rate: Number(data.get("min_approval_rate")),
    locales: String(data.get("locales") || "").split(",").map((c) => c.trim().toUpperCase()).filter(Boolean),
    exclude_previous: data.get("exclude_previous") === "on",
    title: data.get("title"),
  };
  if (data.get("url")) body.url = data.get("url");
  return body;
}

function describe(quote) {
  const c = quote.cost;
  const rate = Math.round(Number(c.fee_rate) * 100);
  const where = quote.sandbox ? "sandbox" : "LIVE";
  let text = `${c.assignments} × ${c.reward} USD = ${c.rewards} USD + MTurk's fee ${rate} % ` +
    `(${c.fee_per_assignment} USD each) = ${c.fees} USD; total ${c.total} USD on the ${where} endpoint.`;
  if (quote.exclude_previous) text += ` ${quote.excluded_workers} earlier worker(s) kept out.`;
  return text;
}

async function quote() {
  show(createError, "");
  createdLine.textContent = "";
  try {
    const answer = await call("POST", "/api/admin/hits/quote", request());
    costLine.textContent = describe(answer);
    if (answer.url_error) show(createError, answer.url_error);
    return answer;
  } catch (exc) {
    costLine.textContent = "";
    show(createError, `Not created: ${exc.message}`);
    return null;
  }
}

quoteButton.addEventListener("click", quote);
form.addEventListener("submit", async (event) => {
  event.preventDefault();
  const answer = await quote();
  if (!answer || answer.url_error) return;
  const where = answer.sandbox ? "the sandbox" : "LIVE MTurk (real money)";
  if (!window.confirm(`Create this HIT on ${where} for ${answer.cost.total} USD?`)) return;
  quoteButton.disabled = createButton.disabled = true;
  createdLine.textContent = "Creating…";
  try {
    const created = await call("POST", "/api/admin/hits", request());
    createdLine.textContent = `Created HIT ${created.hit.hit_id} (${created.hit.status}).` +
      (created.note ? ` ${created.note}` : "");
    listEndpoint.value = String(created.hit.sandbox);
    await load();
  } catch (exc) {
    createdLine.textContent = "";
    show(createError, `Not created: ${exc.message}`);
  } finally {
    quoteButton.disabled = createButton.disabled = false;
  }
});
document.getElementById("hits-endpoint").addEventListener("submit", (event) => {
  event.preventDefault();
  load();
});
if (card) load();
