// The analysis page's human-model panel: the belief model fitted to the selection's
// reachability estimates (GET /api/admin/human-model, the page's own ?mode= and
// ?include=), its 95 % intervals beside the values the stimuli were planned with. The
// robot and condition menus ask again for one robot or one condition. The parameters are
// the report's own, in its order (the belief model's, then the lapse rate and tau).
import { adminCall } from "./admin-api.js";

function number(value) {
  if (value === null || value === undefined) return "–";
  const magnitude = Math.abs(value);
  // Four significant digits everywhere: 11364.7 reads 1.136e+4, not 1.14e+4 (a fit of a
  // small pilot can end that high); below, trailing zeros after the decimal point dropped
  // (1140 stays 1140, 0.5000 reads 0.5, 300.0 reads 300).
  if (magnitude !== 0 && (magnitude < 0.001 || magnitude >= 10000)) return value.toExponential(3);
  const text = value.toPrecision(4);
  return text.includes(".") ? text.replace(/0+$/, "").replace(/\.$/, "") : text;
}

function interval(parameter) {
  if (!parameter.ci95) return parameter.fixed ? "fixed" : "–";
  const [lo, hi] = parameter.ci95;
  const open = parameter.open_ends || [];
  const left = open.includes("lower") ? "≤ " : "";
  const right = open.includes("upper") ? " (open)" : "";
  return `[${left}${number(lo)}, ${number(hi)}]${right}`;
}

function url(panel, form) {
  const params = new URLSearchParams(panel.dataset.query || "");
  for (const name of ["robot", "condition"]) {
    const value = form.elements[name].value;
    if (value) params.set(name, value);
  }
  const text = params.toString();
  return `/api/admin/human-model${text ? `?${text}` : ""}`;
}

function render(report, table, status, notes) {
  const rows = Object.entries(report.parameters).map(([name, parameter]) => {
    const row = document.createElement("tr");
    row.dataset.parameter = name;
    const head = document.createElement("th");
    head.textContent = name;
    row.append(head);
    for (const [className, text] of [
      ["estimate", number(parameter.estimate)],
      ["interval", interval(parameter)],
      ["planner", number(report.planner_config[name])],
    ]) {
      const cell = row.insertCell();
      cell.className = className;
      cell.textContent = text;
    }
    return row;
  });
  table.tBodies[0].replaceChildren(...rows);
  table.hidden = false;
  status.textContent =
    `${report.n_participants} participants, ${report.n_points} answers; ` +
    `log-likelihood ${report.log_likelihood.toFixed(2)}.`;
  notes.replaceChildren(
    ...report.notes.map((note) => {
      const item = document.createElement("li");
      item.textContent = note;
      return item;
    }),
  );
}

async function load(panel) {
  const form = document.getElementById("human-model-filters");
  const table = document.getElementById("human-model-table");
  const status = document.getElementById("human-model-status");
  const notes = document.getElementById("human-model-notes");
  const target = url(panel, form);
  document.getElementById("human-model-json").href = target;
  status.textContent = "Fitting…";
  panel.dataset.state = "loading";
  try {
    const body = await adminCall("GET", target);
    render(body, table, status, notes);
    panel.dataset.state = "ready";
  } catch (error) {
    table.hidden = true;
    if (error.status >= 400 && error.status < 500) {
      // Nothing to fit in this selection (409) or a filter the server refused: say why.
      notes.replaceChildren();
      status.textContent = error.message;
      panel.dataset.state = "empty";
      return;
    }
    status.textContent = `The fit could not be loaded: ${error.message}`;
    panel.dataset.state = "error";
  }
}

function start() {
  const panel = document.getElementById("human-model");
  if (!panel) return;
  const form = document.getElementById("human-model-filters");
  if (panel.dataset.participants === "0") {
    // Nobody in the selection: nothing to ask the server to fit.
    document.getElementById("human-model-status").textContent =
      "No participants in this selection: no reachability estimates to fit.";
    form.hidden = true;
    panel.dataset.state = "empty";
    return;
  }
  form.addEventListener("change", () => load(panel));
  form.addEventListener("submit", (event) => {
    event.preventDefault();
    load(panel);
  });
  load(panel);
}

if (document.readyState === "loading") {
  document.addEventListener("DOMContentLoaded", start);
} else {
  start();
}
