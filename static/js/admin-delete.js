// Deletion on request: the participant page's Delete button and the participants list's
// form by worker ID. Each asks for a confirmation in a dialog, then calls the admin API
// (with the session's CSRF token) and says what went, or why nothing did.
import { adminCall as send } from "./admin-api.js";

// Opens the dialog; resolves true when its confirming button (value ``yes``) closed it.
function confirmed(dialog, yes) {
  return new Promise((resolve) => {
    dialog.returnValue = "";
    dialog.addEventListener("close", () => resolve(dialog.returnValue === yes), { once: true });
    dialog.showModal();
  });
}

const card = document.getElementById("deletion");
if (card) {
  const error = document.getElementById("delete-error");
  document.getElementById("delete-participant").addEventListener("click", async () => {
    error.hidden = true;
    if (!(await confirmed(document.getElementById("delete-confirm"), "delete"))) return;
    const id = card.dataset.participant;
    try {
      await send("DELETE", `/api/admin/participants/${encodeURIComponent(id)}`);
      window.location.assign(`/admin/participants?deleted=${encodeURIComponent(id)}`);
    } catch (exc) {
      error.textContent = `Nothing deleted: ${exc.message}`;
      error.hidden = false;
    }
  });
}

const form = document.getElementById("deletion-form");
if (form) {
  const error = document.getElementById("deletion-error");
  const done = document.getElementById("deletion-done");
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    error.hidden = true;
    done.hidden = true;
    const worker = form.elements.worker_id.value.trim();
    if (!worker) return;
    document.getElementById("deletion-confirm-worker").textContent = worker;
    if (!(await confirmed(document.getElementById("deletion-confirm"), "delete"))) return;
    try {
      const answer = await send("POST", "/api/admin/deletions", { worker_id: worker });
      const runs = answer.deleted.length;
      const rows = answer.deleted.reduce((sum, d) => sum + d.rows_removed, 0);
      done.textContent = `Deleted ${runs} run${runs === 1 ? "" : "s"} of ${worker} (${rows} rows).`;
      done.hidden = false;
      form.reset();
    } catch (exc) {
      error.textContent = `Nothing deleted: ${exc.message}`;
      error.hidden = false;
    }
  });
}
