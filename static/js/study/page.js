// What every step of the participant's page shares: the page's entry data, the server's
// facts, the API client, the state of the step on screen, and the ways a step shows
// itself, reports a failure and hands over to the next one (render).

import { Api } from "../api.js";
import { browserStorage, tabStorage } from "../storage.js";

export const root = document.getElementById("study");
export const entry = { ...root.dataset };
// What the server owns and the page shows: the Likert statements, the game's reward rule,
// the step kinds with their labels and layout.
export const FACTS = JSON.parse(document.getElementById("study-facts").textContent);
export const api = new Api();
export const $ = (id) => document.getElementById(id);
export const sleep = (ms) => new Promise((resolve) => setTimeout(resolve, ms));

// The page's state: the session as the server last said it, the board or player on
// screen (destroy, resize, enabled), and the render generation. Each render starts a new
// generation; what an earlier one still awaits is then dropped.
export const state = { session: null, active: null, generation: 0 };

// Each step kind's screen (filled in by study.js): screens[kind](step, stale), where
// stale() is true once another render has begun.
export const screens = {};

function randomId() {
  const bytes = new Uint8Array(16);
  crypto.getRandomValues(bytes);
  return Array.from(bytes, (b) => b.toString(16).padStart(2, "0")).join("");
}

// Direct participants get a random id kept in this browser, so a reload resumes; a
// preview link's, one per condition, so each condition's link starts its own run.
export function identity() {
  if (entry.source === "direct") {
    const preview = entry.condition ? `:${entry.condition}` : "";
    const key = `calib:direct-worker:${entry.mode}${preview}`;
    let id = browserStorage.get(key);
    if (!id) {
      id = `direct-${randomId()}`;
      browserStorage.set(key, id);
    }
    return { worker_id: id, assignment_id: id, hit_id: "" };
  }
  return { worker_id: entry.workerId, assignment_id: entry.assignmentId, hit_id: entry.hitId };
}

export function storageKey() {
  const id = identity();
  return `calib:${entry.mode}:${entry.source}:${id.worker_id}:${id.assignment_id}`;
}

function visibleScreen() {
  return root.querySelector("[data-screen]:not([hidden])");
}

export function show(name) {
  for (const section of root.querySelectorAll("[data-screen]")) {
    section.hidden = section.dataset.screen !== name;
  }
  const kind = FACTS.steps[name];
  document.body.dataset.layout = kind && kind.board ? "board" : "text";
}

// Keyboard focus never rests on a hidden control or on the page's body: it goes to the
// heading of the screen on view (screen readers read from there).
export function settleFocus() {
  const screen = visibleScreen();
  const focused = document.activeElement;
  if (!screen || (focused && focused !== document.body && screen.contains(focused))) return;
  const heading = screen.querySelector("h2");
  if (heading) heading.focus({ preventScroll: true });
}

export function hideError() {
  const box = $("error");
  const hadFocus = box.contains(document.activeElement);
  box.hidden = true;
  if (hadFocus) settleFocus();
}

// What the page observes goes to the server as events (best effort, never in the way).
export function report(kind, data = {}) {
  if (!api.token) return;
  api.post("/api/events", { kind, data }).catch(() => {});
}

// A button press, once: the second click of a double click (detail 2) is not a new press.
export function onPress(button, handler) {
  button.onclick = (event) => {
    if (event.detail > 1) return;
    handler(event);
  };
}

// The message of a failure appears next to the button of the screen on view, in sight and
// focused, with one button that always leads somewhere.
export function showError(message, label, retry) {
  report("error_shown", { message: String(message).slice(0, 300) });
  const box = $("error");
  const screen = visibleScreen();
  const slot = (screen && (screen.querySelector(".actions") || screen)) || root;
  const button = [...slot.children].find((el) => el.tagName === "BUTTON");
  slot.insertBefore(box, button || null);
  $("error-text").textContent = message;
  const retryButton = $("error-retry");
  retryButton.hidden = !retry;
  retryButton.textContent = label || "Try again";
  box.hidden = false;
  if (retry) {
    onPress(retryButton, () => {
      hideError();
      guard(retry, { button: retryButton });
    });
    retryButton.focus();
  } else {
    box.focus();
  }
  box.scrollIntoView({ block: "nearest" });
}

export async function resync() {
  state.session = await api.get("/api/session");
  render(state.session.step);
}

// Try again after a failure the server did not refuse (no connection, 5xx): the stored
// step decides. Still the step on screen: the same request again (every answer is
// replay-safe, and what the participant entered is still there); another step: that one.
function retryOnStep(action, index) {
  return async () => {
    const current = await api.get("/api/session");
    state.session = current;
    if (current.step.index !== index) render(current.step);
    else await action();
  };
}

function failed(error, action, retry) {
  if (error.status === 401) {
    tabStorage.remove(storageKey());
    api.token = null;
    showError(
      "Your session was not found. Press the button to continue where you were.",
      "Continue",
      () => location.reload(),
    );
  } else if (!state.session) {
    showError(error.message, "Try again", action);
  } else if (error.status >= 400 && error.status < 500 && error.status !== 429) {
    // Refused (a step conflict from a stale tab, an object no longer on the table, ...):
    // sending it again would be refused again, so the way on is the server's step. A 409
    // says this tab is behind the server (another tab or a newer step moved on): its
    // step's buttons are disabled until the server's step is shown.
    const tooSoon = error.detail && error.detail.message === "too_soon";
    if (error.status === 409 && !tooSoon) disableStaleStep();
    showError(
      `${error.message} Press the button to go to your current step.`,
      "Go to my current step",
      resync,
    );
  } else {
    showError(error.message, "Try again", retry || retryOnStep(action, state.session.step.index));
  }
}

// The buttons of the step on screen, once the server has said the tab is stale: pressed,
// they could only be refused again. The next render enables them again.
function disableStaleStep() {
  const screen = visibleScreen();
  if (!screen) return;
  for (const button of screen.querySelectorAll(".actions button, .demo-buttons button")) {
    if (button.id === "error-retry" || button.disabled) continue;
    button.disabled = true;
    button.dataset.stale = "1";
  }
  if (state.active && "enabled" in state.active) state.active.enabled = false;
}

function enableAfterStale() {
  for (const button of root.querySelectorAll("button[data-stale]")) {
    button.disabled = false;
    delete button.dataset.stale;
  }
}

// Runs an action; a failure shows its message with a way on. A button passed in takes no
// second press while its action runs (it stays focusable: aria-disabled, not disabled).
export async function guard(action, { button = null, gen = state.generation, retry = null } = {}) {
  if (button) {
    if (button.dataset.busy) return;
    button.dataset.busy = "1";
    button.setAttribute("aria-disabled", "true");
  }
  hideError();
  try {
    await action();
  } catch (error) {
    if (gen === state.generation) failed(error, action, retry);
  } finally {
    if (button) {
      delete button.dataset.busy;
      button.removeAttribute("aria-disabled");
    }
  }
}

export function blocked(title, text) {
  $("blocked-title").textContent = title;
  $("blocked-text").textContent = text;
  show("blocked");
  settleFocus();
}

function progress(step) {
  $("progress").hidden = false;
  const name = FACTS.steps[step.kind].label;
  const label = step.robot ? `Robot ${step.robot}: ${name}` : name;
  $("progress-text").textContent = `Step ${step.index + 1} of ${step.total} · ${label}`;
  $("progress-fill").style.width = `${(100 * step.index) / (step.total - 1)}%`;
}

export function render(step) {
  state.generation += 1;
  const gen = state.generation;
  if (state.active && state.active.destroy) state.active.destroy();
  state.active = null;
  enableAfterStale();
  state.session.step = step;
  progress(step);
  if (!history.state || history.state.index !== step.index) {
    history.pushState({ index: step.index }, "");
  }
  for (const el of root.querySelectorAll("[data-robot-name]")) el.textContent = step.robot || "";
  hideError();
  show(step.kind);
  window.scrollTo(0, 0);
  settleFocus();
  const key = `${step.index}:${step.kind}`;
  root.dataset.step = key;
  delete root.dataset.ready;
  guard(
    async () => {
      await screens[step.kind](step, () => gen !== state.generation);
      // The screen is drawn and listening (tests and assistive tools wait for this).
      if (gen === state.generation) root.dataset.ready = key;
    },
    { gen, retry: resync },
  );
}

// A robot's demonstrations do not change once its calibration is over: the ones fetched
// there also draw the estimate's and the game's boards (a page loaded later fetches them).
const demoCache = new Map();
export async function demonstrations(robot, fresh = false) {
  if (!fresh && demoCache.has(robot)) return demoCache.get(robot);
  const data = await api.get(`/api/robots/${robot}/demonstrations`);
  demoCache.set(robot, data);
  return data;
}
