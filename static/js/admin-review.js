// The participant page's review: saves the decision through the admin API (with the
// session's CSRF token) and reloads the page to show it; a refusal is shown beside the form.
import { adminCall } from "./admin-api.js";

const form = document.getElementById("review-form");
const error = document.getElementById("review-error");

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
      await adminCall("POST", `/api/admin/participants/${encodeURIComponent(id)}/review`, body);
      window.location.reload();
    } catch (exc) {
      error.textContent = `Not saved: ${exc.message}`;
      error.hidden = false;
    }
  });
}
