// The study's end: the completion code once every answer is acknowledged (and back to
// MTurk or Prolific), or the screen-out for a participant the comprehension check stopped.

import { $, api, entry, root, settleFocus, show } from "./page.js";

const MTURK_HOSTS = new Set(["www.mturk.com", "workersandbox.mturk.com"]);

function turkSubmitUrl() {
  try {
    const url = new URL(entry.turkSubmitTo);
    if (url.protocol === "https:" && MTURK_HOSTS.has(url.hostname)) {
      return `https://${url.hostname}/mturk/externalSubmit`;
    }
  } catch {
    return null;
  }
  return null;
}

// The code appears only once the server has acknowledged every answer (step "done").
export async function done() {
  const result = await api.post("/api/complete");
  $("completion-code").textContent = result.completion_code;
  $("code-line").hidden = false;
  root.dataset.completionCode = result.completion_code;
  const submitUrl = entry.source === "mturk" ? turkSubmitUrl() : null;
  if (submitUrl) {
    const form = $("mturk-form");
    form.action = submitUrl;
    $("mturk-assignment").value = entry.assignmentId;
    $("mturk-code").value = result.completion_code;
    form.hidden = false;
    let seconds = 10;
    const tick = () => {
      $("mturk-countdown").textContent = `in ${seconds} s`;
      if (seconds <= 0) form.submit();
      else setTimeout(tick, 1000);
      seconds -= 1;
    };
    tick();
  }
  if (entry.source === "prolific" && result.completion_url) {
    backToProlific(result.completion_url, $("prolific-link"), $("prolific-countdown"));
    $("prolific-line").hidden = false;
  }
}

const PROLIFIC_SECONDS = 5;
// The countdown running (one at a time: the step shown again starts it afresh).
let prolificTimer = null;

// Prolific's completion URL: the page goes there by itself after a visible countdown, and
// the link stays for a browser that blocks the redirect.
function backToProlific(url, link, countdown) {
  link.href = url;
  clearTimeout(prolificTimer);
  let seconds = PROLIFIC_SECONDS;
  const tick = () => {
    if (seconds <= 0) {
      countdown.textContent = "Returning to Prolific…";
      window.location.assign(url);
      return;
    }
    countdown.textContent = `Returning to Prolific in ${seconds} s.`;
    seconds -= 1;
    prolificTimer = setTimeout(tick, 1000);
  };
  tick();
}

// Screened out (the comprehension check failed as often as it is offered): the study ends
// here, with the study's screen-out code for Prolific when it has one.
export function screenedOut(info) {
  show("screened-out");
  settleFocus();
  root.dataset.screenedOut = "1";
  const hasCode = Boolean(info && info.code);
  $("screened-code-line").hidden = !hasCode;
  if (hasCode) $("screened-code").textContent = info.code;
  if (entry.source === "prolific" && info && info.url) {
    $("screened-return").hidden = true;
    backToProlific(info.url, $("screened-prolific-link"), $("screened-countdown"));
    $("screened-prolific-line").hidden = false;
  }
}
