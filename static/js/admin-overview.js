// The overview keeps its live parts current without a reload: every 3 s it reads the
// admin API (same origin, with the session cookie) and updates the counters, the monitor
// of the participants taking the study now, and the pilot's progress and participants.
import { adminCall } from "./admin-api.js";

const PERIOD_MS = 3000;

const getJson = (url) => adminCall("GET", url);

function clock(seconds) {
  const s = Math.max(0, Math.floor(seconds));
  return `${Math.floor(s / 60)}:${String(s % 60).padStart(2, "0")}`;
}

function cell(row, className, text) {
  const td = row.insertCell();
  if (className) td.className = className;
  td.textContent = text;
  return td;
}

function renderMonitor(monitor) {
  const section = document.getElementById("monitor");
  const body = document.querySelector("#monitor-table tbody");
  if (!section || !body) return;
  const rows = monitor.participants.map((m) => {
    const row = document.createElement("tr");
    row.dataset.id = m.participant_id;
    row.dataset.step = String(m.step.index);
    if (m.stalled) row.className = "stalled";
    const link = document.createElement("a");
    link.href = `/admin/participants/${encodeURIComponent(m.participant_id)}`;
    link.textContent = m.participant_id.slice(0, 8);
    row.insertCell().append(link);
    cell(row, "", m.mode);
    cell(row, "", m.condition);
    const robot = m.step.robot ? ` ${m.step.robot}` : "";
    cell(row, "step", `${m.step.index}/${m.step.total} ${m.step.kind}${robot}`);
    cell(row, "on-step", clock(m.seconds_on_step));
    cell(row, "last-seen", m.last_seen.slice(11, 19));
    cell(row, "state", m.stalled ? "stalled" : "");
    return row;
  });
  body.replaceChildren(...rows);
  document.getElementById("monitor-count").textContent = String(rows.length);
  section.dataset.updated = monitor.now;
}

function pilotText(pilot) {
  if (pilot.running) {
    return `Running: ${pilot.done} / ${pilot.requested} simulated participants…`;
  }
  const last = pilot.last;
  if (!last) return "";
  let text = `Last run: ${last.completed} of ${last.requested} completed`;
  if (last.seconds) text += ` in ${last.seconds.toFixed(1)} s`;
  if (last.n_errors) text += `, ${last.n_errors} errors: ${last.errors[0]}`;
  return `${text}.`;
}

async function refresh() {
  try {
    const [overview, debug, pilot, monitor] = await Promise.all(
      [
        "/api/admin/overview",
        "/api/admin/overview?mode=debug",
        "/api/admin/pilot",
        "/api/admin/monitor",
      ].map(getJson),
    );
    document.getElementById("live-now").textContent = overview.live_now;
    document.getElementById("n-completed").textContent = overview.by_status.completed;
    document.getElementById("pilot-n").textContent = debug.n_participants;
    document.getElementById("pilot-completed").textContent = debug.by_status.completed;
    const status = document.getElementById("pilot-status");
    if (status) {
      status.textContent = pilotText(pilot);
      status.dataset.running = pilot.running ? "true" : "false";
    }
    renderMonitor(monitor);
    document.body.dataset.refreshed = new Date().toISOString();
    delete document.body.dataset.refreshError;
  } catch (exc) {
    // A dropped request (server restarting, session expired) leaves the page as it was.
    document.body.dataset.refreshError = String(exc);
  } finally {
    setTimeout(refresh, PERIOD_MS);
  }
}

setTimeout(refresh, PERIOD_MS);
