// The overview's debug link: asks the admin API for a signed link (with the session's
// CSRF token in its header) and shows it, as an absolute URL of this server.
const form = document.getElementById("debug-link-form");
const result = document.getElementById("debug-link-result");
const link = document.getElementById("debug-link-url");
const expiry = document.getElementById("debug-link-expiry");
const error = document.getElementById("debug-link-error");

function problem(body, status) {
  const detail = body && body.detail;
  if (Array.isArray(detail)) return detail.map((d) => d.msg).join("; ");
  return typeof detail === "string" ? detail : `the server answered ${status}`;
}

form.addEventListener("submit", async (event) => {
  event.preventDefault();
  result.hidden = true;
  error.hidden = true;
  const hours = Number(form.elements.hours.value);
  try {
    const response = await fetch("/api/admin/debug-links", {
      method: "POST",
      credentials: "same-origin",
      headers: { "Content-Type": "application/json", "X-CSRF-Token": document.body.dataset.csrf },
      body: JSON.stringify({ hours }),
    });
    const body = await response.json().catch(() => null);
    if (!response.ok) throw new Error(problem(body, response.status));
    const url = new URL(body.url, window.location.origin).href;
    link.href = url;
    link.textContent = url;
    expiry.textContent = `valid until ${new Date(body.expires_at).toLocaleString()}`;
    expiry.dataset.expiresAt = body.expires_at;
    result.hidden = false;
  } catch (exc) {
    error.textContent = `No link: ${exc.message}`;
    error.hidden = false;
  }
});
