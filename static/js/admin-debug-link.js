// The overview's debug link and preview links (one per condition): asks the admin API for
// signed links (with the session's CSRF token in its header) and shows them, as absolute
// URLs of this server.
import { adminCall } from "./admin-api.js";

const form = document.getElementById("debug-link-form");
const result = document.getElementById("debug-link-result");
const link = document.getElementById("debug-link-url");
const expiry = document.getElementById("debug-link-expiry");
const error = document.getElementById("debug-link-error");

const ask = (path, hours) => adminCall("POST", path, { hours });

const absolute = (url) => new URL(url, window.location.origin).href;

form.addEventListener("submit", async (event) => {
  event.preventDefault();
  result.hidden = true;
  error.hidden = true;
  const hours = Number(form.elements.hours.value);
  try {
    const body = await ask("/api/admin/debug-links", hours);
    const url = absolute(body.url);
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

const previewForm = document.getElementById("preview-links-form");
const previewResult = document.getElementById("preview-links-result");
const previewList = document.getElementById("preview-links");
const previewExpiry = document.getElementById("preview-links-expiry");
const previewError = document.getElementById("preview-links-error");

previewForm.addEventListener("submit", async (event) => {
  event.preventDefault();
  previewResult.hidden = true;
  previewError.hidden = true;
  try {
    const body = await ask("/api/admin/preview-links", Number(previewForm.elements.hours.value));
    previewList.replaceChildren(
      ...body.links.map(({ condition, url }) => {
        const item = document.createElement("li");
        const link = document.createElement("a");
        link.href = absolute(url);
        link.textContent = absolute(url);
        link.target = "_blank";
        link.rel = "noopener";
        link.dataset.condition = condition;
        item.append(`${condition}: `, link);
        return item;
      }),
    );
    previewExpiry.textContent = `valid until ${new Date(body.expires_at).toLocaleString()}`;
    previewExpiry.dataset.expiresAt = body.expires_at;
    previewResult.hidden = false;
  } catch (exc) {
    previewError.textContent = `No links: ${exc.message}`;
    previewError.hidden = false;
  }
});
