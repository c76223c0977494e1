// The overview keeps its live numbers current: every few seconds it reads the admin API
// (with the session cookie) and updates the counters and the pilot's progress.
const PERIOD_MS = 5000;

async function refresh() {
  try {
    const [overview, pilot] = await Promise.all(
      ["/api/admin/overview", "/api/admin/pilot"].map(async (url) => {
        const response = await fetch(url, { credentials: "same-origin" });
        if (!response.ok) throw new Error(`${url}: ${response.status}`);
        return response.json();
      }),
    );
    document.getElementById("live-now").textContent = overview.live_now;
    document.getElementById("n-completed").textContent = overview.by_status.completed;
    const status = document.getElementById("pilot-status");
    if (status && pilot.running) {
      status.textContent = `Running: ${pilot.done} / ${pilot.requested} simulated participants…`;
    }
    document.body.dataset.refreshed = new Date().toISOString();
  } catch (exc) {
    // A dropped request (server restarting, session expired) leaves the page as it was.
    document.body.dataset.refreshError = String(exc);
  }
}

setInterval(refresh, PERIOD_MS);
