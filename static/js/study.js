// The participant's page: reads the stored step from the server and renders it. The
// server owns the step; the page only ever shows what GET /api/session says, so a reload,
// a new tab or the back button lands on the stored step. The steps' screens are in
// study/, what they share (state, errors, render) in study/page.js.

import { browserStorage, tabStorage } from "./storage.js";
import { calibration } from "./study/calibration.js";
import { collaboration } from "./study/collaboration.js";
import { done } from "./study/ending.js";
import { instructions } from "./study/instructions.js";
import { estimate, probe } from "./study/marks.js";
import {
  $,
  FACTS,
  api,
  blocked,
  entry,
  guard,
  identity,
  onPress,
  report,
  resync,
  root,
  screens,
  settleFocus,
  show,
  state,
  storageKey,
} from "./study/page.js";
import { demographics, survey } from "./study/questions.js";

Object.assign(screens, {
  instructions,
  calibration,
  probe,
  estimate,
  collaboration,
  survey,
  demographics,
  done,
});
// Every step kind the server names has its screen (a new kind fails here, not mid-study).
for (const kind of Object.keys(FACTS.steps)) {
  if (!screens[kind]) throw new Error(`the page has no screen for step kind ${kind}`);
}

// {device, text}: what keeps this browser from taking part (null when nothing does). The
// window is measured where the page is: inside MTurk's frame, the frame's own size.
function browserProblems() {
  const mobile =
    Boolean(navigator.userAgentData && navigator.userAgentData.mobile) ||
    /Mobi|Android|iPhone|iPad|iPod/i.test(navigator.userAgent);
  const device = mobile || !window.matchMedia("(any-pointer: fine)").matches;
  const width = Number(entry.minWidth);
  const height = Number(entry.minHeight);
  const small = window.innerWidth < width || window.innerHeight < height;
  if (!device && !small) return null;
  if (device) {
    return {
      device,
      text:
        "This study cannot be done on a phone or a tablet: it needs a desktop or laptop " +
        "computer with a mouse or touchpad.",
    };
  }
  return {
    device,
    text:
      `Your browser window is ${window.innerWidth} × ${window.innerHeight} pixels, and the study ` +
      `needs at least ${width} × ${height}. Please maximise the window or zoom out (Ctrl and −); ` +
      "the study starts as soon as the window is large enough.",
  };
}

// Nothing is stored before the check passes: a worker sent to another device has not started.
function browserCheck(next) {
  if (!browserProblems()) {
    next();
    return;
  }
  const describe = () => {
    const problem = browserProblems();
    if (problem) {
      $("check-text").textContent = problem.text;
      // A phone does not become a computer: no "Check again" there.
      $("check-again").hidden = problem.device;
    }
    return problem;
  };
  describe();
  show("check");
  settleFocus();
  const again = () => {
    if (describe()) return;
    window.removeEventListener("resize", again);
    next();
  };
  onPress($("check-again"), again);
  window.addEventListener("resize", again);
}

function consent() {
  show("consent");
  const box = $("consent-box");
  const button = $("consent-button");
  box.onchange = () => {
    button.disabled = !box.checked;
  };
  onPress(button, () => guard(startSession, { button }));
}

async function startSession() {
  const body = { ...identity(), source: entry.source, mode: entry.mode, consent: true };
  if (entry.turkSubmitTo) body.turk_submit_to = entry.turkSubmitTo;
  if (entry.mode === "debug" && entry.debugLink) body.debug_link = entry.debugLink;
  let created;
  try {
    created = await api.post("/api/sessions", body);
  } catch (error) {
    if (error.status === 409) {
      blocked("You cannot take part again", error.message);
      return;
    }
    if (error.status === 403) {
      blocked(
        "The study is closed",
        "Thank you for your interest. The study has all the participants it needs; please return the task.",
      );
      return;
    }
    throw error;
  }
  api.token = created.token;
  tabStorage.set(storageKey(), created.token);
  browserStorage.set(`${storageKey()}:consented`, "1");
  await resync();
}

async function main() {
  if (entry.source === "mturk" && (!entry.workerId || !entry.assignmentId)) {
    blocked(
      "This link is incomplete",
      "The link lacks your worker or assignment ID. Please open the study from Mechanical Turk again.",
    );
    return;
  }
  const key = storageKey();
  api.token = tabStorage.get(key);
  if (api.token) {
    try {
      await resync();
      return;
    } catch (error) {
      if (error.status !== 401) throw error;
      api.token = null;
      tabStorage.remove(key);
    }
  }
  browserCheck(() => {
    if (browserStorage.get(`${key}:consented`)) guard(startSession);
    else consent();
  });
}

window.addEventListener("popstate", () => {
  if (state.session) guard(resync);
});
// A board draws itself again whenever its canvas changes size (the window, the frame).
const boards = new ResizeObserver((entries) => {
  const active = state.active;
  if (active && active.resize && entries.some((e) => e.target === active.canvas)) active.resize();
});
for (const canvas of root.querySelectorAll("canvas.stage")) boards.observe(canvas);
let resized = null;
window.addEventListener("resize", () => {
  clearTimeout(resized);
  resized = setTimeout(
    () => report("window_resized", { width: window.innerWidth, height: window.innerHeight }),
    1000,
  );
});
document.addEventListener("visibilitychange", () => {
  report(document.hidden ? "page_hidden" : "page_visible");
});
guard(main);
