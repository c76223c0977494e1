// The participant page's review: saves the decision through the admin API (with the
// session's CSRF token) and reloads the page to show it; a refusal is shown beside the form.
const form = document.getElementById("review-form");
const error = document.getElementById("review-error");

function problem(body, status) {
  const detail = body && body.detail;
  if (Array.isArray(detail)) {
    return detail.map((d) => `${(d.loc || []).slice(1).join(".")}: ${d.msg}`).join("; ");
  }
  return typeof detail === "string" ? detail : `the server answered ${status}`;
}

if (form) {
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    error.hidden = true;
    const id = document.getElementById("review").dataset.participant;
    const reason = form.elements.reason.value.trim();
    const bonus = form.elements.bonus.value.trim();
    const body = {
      decision: form.elements.decision.value,
      reason: reason || null,
      bonus: bonus === "" ? null : Number(bonus),
    };
    try {
      const response = await fetch(`/api/admin/participants/${encodeURIComponent(id)}/review`, {
        method: "POST",
        credentials: "same-origin",
        headers: { "Content-Type": "application/json", "X-CSRF-Token": document.body.dataset.csrf },
        body: JSON.stringify(body),
      });
      const answer = await response.json().catch(() => null);
      if (!response.ok) throw new Error(problem(answer, response.status));
      window.location.reload();
    } catch (exc) {
      error.textContent = `Not saved: ${exc.message}`;
      error.hidden = false;
    }
  });
}
