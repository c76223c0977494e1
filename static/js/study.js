// The participant's page: reads the stored step from the server and renders it. The
// server owns the step; the page only ever shows what GET /api/session says, so a reload,
// a new tab or the back button lands on the stored step.

import { Api } from "./api.js";
import { EstimateBoard } from "./estimate.js";
import { GameBoard } from "./game.js";
import { DemoPlayer } from "./player.js";
import { browserStorage, tabStorage } from "./storage.js";
import { buildSurvey, readSurvey } from "./survey.js";

const root = document.getElementById("study");
const entry = { ...root.dataset };
// What the server owns and the page shows: the Likert statements, the game's reward rule.
const FACTS = JSON.parse(document.getElementById("study-facts").textContent);
const api = new Api();
const $ = (id) => document.getElementById(id);
const MTURK_HOSTS = new Set(["www.mturk.com", "workersandbox.mturk.com"]);
const LABELS = {
  instructions: "Instructions",
  calibration: "watch the demonstrations",
  probe: "where can it reach now?",
  estimate: "where can it reach?",
  collaboration: "clear the table",
  survey: "your opinion",
  demographics: "About you",
  done: "Finished",
};

const BOARD_STEPS = new Set(["calibration", "probe", "estimate", "collaboration", "survey"]);
// How often a view report the server calls too soon is sent again before it is an error.
const TOO_SOON_TRIES = 8;

let session = null;
let active = null;
// Each render starts a new generation; what an earlier one still awaits is then dropped.
let generation = 0;

const sleep = (ms) => new Promise((resolve) => setTimeout(resolve, ms));

function randomId() {
  const bytes = new Uint8Array(16);
  crypto.getRandomValues(bytes);
  return Array.from(bytes, (b) => b.toString(16).padStart(2, "0")).join("");
}

// Direct participants get a random id kept in this browser, so a reload resumes; a
// preview link's, one per condition, so each condition's link starts its own run.
function identity() {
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

function storageKey() {
  const id = identity();
  return `calib:${entry.mode}:${entry.source}:${id.worker_id}:${id.assignment_id}`;
}

function visibleScreen() {
  return root.querySelector("[data-screen]:not([hidden])");
}

function show(name) {
  for (const section of root.querySelectorAll("[data-screen]")) {
    section.hidden = section.dataset.screen !== name;
  }
  document.body.dataset.layout = BOARD_STEPS.has(name) ? "board" : "text";
}

// Keyboard focus never rests on a hidden control or on the page's body: it goes to the
// heading of the screen on view (screen readers read from there).
function settleFocus() {
  const screen = visibleScreen();
  const focused = document.activeElement;
  if (!screen || (focused && focused !== document.body && screen.contains(focused))) return;
  const heading = screen.querySelector("h2");
  if (heading) heading.focus({ preventScroll: true });
}

function hideError() {
  const box = $("error");
  const hadFocus = box.contains(document.activeElement);
  box.hidden = true;
  if (hadFocus) settleFocus();
}

// What the page observes goes to the server as events (best effort, never in the way).
function report(kind, data = {}) {
  if (!api.token) return;
  api.post("/api/events", { kind, data }).catch(() => {});
}

// A button press, once: the second click of a double click (detail 2) is not a new press.
function onPress(button, handler) {
  button.onclick = (event) => {
    if (event.detail > 1) return;
    handler(event);
  };
}

// The message of a failure appears next to the button of the screen on view, in sight and
// focused, with one button that always leads somewhere.
function showError(message, label, retry) {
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

async function resync() {
  session = await api.get("/api/session");
  render(session.step);
}

// Try again after a failure the server did not refuse (no connection, 5xx): the stored
// step decides. Still the step on screen: the same request again (every answer is
// replay-safe, and what the participant entered is still there); another step: that one.
function retryOnStep(action, index) {
  return async () => {
    const current = await api.get("/api/session");
    session = current;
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
  } else if (!session) {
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
    showError(error.message, "Try again", retry || retryOnStep(action, session.step.index));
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
  if (active && "enabled" in active) active.enabled = false;
}

function enableAfterStale() {
  for (const button of root.querySelectorAll("button[data-stale]")) {
    button.disabled = false;
    delete button.dataset.stale;
  }
}

// Runs an action; a failure shows its message with a way on. A button passed in takes no
// second press while its action runs (it stays focusable: aria-disabled, not disabled).
async function guard(action, { button = null, gen = generation, retry = null } = {}) {
  if (button) {
    if (button.dataset.busy) return;
    button.dataset.busy = "1";
    button.setAttribute("aria-disabled", "true");
  }
  hideError();
  try {
    await action();
  } catch (error) {
    if (gen === generation) failed(error, action, retry);
  } finally {
    if (button) {
      delete button.dataset.busy;
      button.removeAttribute("aria-disabled");
    }
  }
}

function blocked(title, text) {
  $("blocked-title").textContent = title;
  $("blocked-text").textContent = text;
  show("blocked");
  settleFocus();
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

function progress(step) {
  $("progress").hidden = false;
  const label = step.robot ? `Robot ${step.robot}: ${LABELS[step.kind]}` : LABELS[step.kind];
  $("progress-text").textContent = `Step ${step.index + 1} of ${step.total} · ${label}`;
  $("progress-fill").style.width = `${(100 * step.index) / (step.total - 1)}%`;
}

function render(step) {
  generation += 1;
  const gen = generation;
  if (active && active.destroy) active.destroy();
  active = null;
  enableAfterStale();
  session.step = step;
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
      await SCREENS[step.kind](step, () => gen !== generation);
      // The screen is drawn and listening (tests and assistive tools wait for this).
      if (gen === generation) root.dataset.ready = key;
    },
    { gen, retry: resync },
  );
}

// -- the steps ------------------------------------------------------------------------
// Each takes the step and stale(), true once another render has begun: after each await a
// step checks it before it touches the page.

async function instructions(step, stale) {
  const { questions, screened_out: screened } = await api.get("/api/instructions");
  if (stale()) return;
  if (screened) {
    screenedOut(screened);
    return;
  }
  const form = $("quiz");
  form.replaceChildren();
  form.onchange = (event) => {
    const fieldset = event.target.closest("fieldset");
    if (fieldset) fieldset.classList.remove("missing");
  };
  for (const question of questions) {
    const fieldset = document.createElement("fieldset");
    fieldset.dataset.question = question.id;
    const legend = document.createElement("legend");
    legend.textContent = question.text;
    fieldset.append(legend);
    for (const choice of question.choices) {
      const label = document.createElement("label");
      label.className = "choice";
      const input = document.createElement("input");
      input.type = "radio";
      input.name = question.id;
      input.value = choice;
      label.append(input, document.createTextNode(` ${choice}`));
      fieldset.append(label);
    }
    form.append(fieldset);
  }
  $("quiz-feedback").textContent = "";
  const button = $("quiz-submit");
  onPress(button, () =>
    guard(
      async () => {
        const answers = {};
        for (const question of questions) {
          const chosen = form.querySelector(`input[name="${CSS.escape(question.id)}"]:checked`);
          if (chosen) answers[question.id] = chosen.value;
        }
        if (Object.keys(answers).length < questions.length) {
          $("quiz-feedback").textContent = "Please answer every question.";
          return;
        }
        const result = await api.post("/api/instructions", { answers });
        if (result.passed) {
          render(result.step);
          return;
        }
        if (result.screened_out) {
          screenedOut(result.screened_out);
          return;
        }
        for (const fieldset of form.querySelectorAll("fieldset")) {
          fieldset.classList.toggle("missing", result.wrong.includes(fieldset.dataset.question));
        }
        $("quiz-feedback").textContent =
          "Some answers (marked) are not right. Please read the instructions again and correct them.";
      },
      { button },
    ),
  );
}

// A view report, sent again (silently) while the server answers that the demonstration
// cannot have been watched yet by its own clock.
async function sendView(robot, view) {
  for (let attempt = 1; ; attempt += 1) {
    try {
      await api.post(`/api/robots/${robot}/views`, view);
      return;
    } catch (error) {
      const detail = error.detail;
      const tooSoon = error.status === 409 && detail && detail.message === "too_soon";
      if (!tooSoon || attempt >= TOO_SOON_TRIES) throw error;
      await sleep(Math.min(Math.max(Number(detail.retry_after_ms) || 0, 100), 30_000));
    }
  }
}

// A robot's demonstrations do not change once its calibration is over: the ones fetched
// there also draw the estimate's and the game's boards (a page loaded later fetches them).
const demoCache = new Map();
async function demonstrations(robot, fresh = false) {
  if (!fresh && demoCache.has(robot)) return demoCache.get(robot);
  const data = await api.get(`/api/robots/${robot}/demonstrations`);
  demoCache.set(robot, data);
  return data;
}

async function calibration(step, stale) {
  const robot = step.robot;
  const next = $("calibration-next");
  const status = $("demo-status");
  const container = $("demo-buttons");
  // Nothing of the previous calibration step stays to be pressed while this one's
  // demonstrations come (with probes, the next one may still be being planned).
  next.hidden = true;
  container.replaceChildren();
  status.textContent = "Preparing the demonstration…";
  const data = await demonstrations(robot, true);
  if (stale()) return;
  const canvas = $("demo-canvas");
  const player = new DemoPlayer(canvas, data.robot, data.demos);
  const total = data.demos.length;
  // Played to its end in this page (or counted by the server before it was loaded).
  const watched = new Set(data.viewed);
  // Views not yet acknowledged by the server, oldest first.
  const unsent = [];
  let playing = null;
  let sending = false;
  let last = null;
  active = { canvas, destroy: () => player.stop(), resize: () => player.resize() };

  // The buttons are made once and updated in place, so focus stays on the one pressed.
  const buttons = data.demos.map((demo, i) => {
    const button = document.createElement("button");
    button.type = "button";
    button.className = "demo-button";
    button.dataset.demo = String(i);
    onPress(button, () => play(i));
    return button;
  });
  container.replaceChildren(...buttons);
  const refresh = () => {
    buttons.forEach((button, i) => {
      const seen = watched.has(i);
      button.textContent = `${seen ? "↻ Replay" : "▶ Play"} demonstration ${i + 1}`;
      button.disabled = !(i === 0 || watched.has(i - 1));
      button.classList.toggle("seen", seen);
      button.classList.toggle("playing", playing === i);
      if (playing === null) button.removeAttribute("aria-disabled");
      else button.setAttribute("aria-disabled", "true");
    });
  };
  const describe = () => {
    const left = total - watched.size;
    const saving = unsent.length ? " Saving…" : "";
    if (playing !== null) {
      status.textContent = `Playing demonstration ${playing + 1} of ${total}…`;
    } else if (!left) {
      status.textContent = saving ? "Saving…" : "Checking…";
    } else if (last === null) {
      status.textContent = `Press a button to play a demonstration.${saving}`;
    } else {
      status.textContent = `Demonstration ${last + 1} finished. ${left} to go.${saving}`;
    }
  };

  // Once every view is acknowledged, the server's step says whether the robot is done.
  const settle = async () => {
    if (watched.size < total || unsent.length) return;
    const current = await api.get("/api/session");
    if (stale()) return;
    session = current;
    if (current.step.index > step.index) {
      status.textContent = "You have watched every demonstration.";
      next.hidden = false;
      onPress(next, () => render(current.step));
      return;
    }
    // A view the server did not count (cut short): those demonstrations play again.
    const again = await demonstrations(robot, true);
    if (stale()) return;
    watched.clear();
    for (const i of again.viewed) watched.add(i);
    refresh();
    status.textContent = "A demonstration was not seen to its end. Please play it again.";
  };

  const flush = async () => {
    if (sending) return;
    sending = true;
    try {
      while (unsent.length) {
        await sendView(robot, unsent[0]);
        unsent.shift();
        if (!stale()) describe();
      }
    } catch (error) {
      if (!stale()) status.textContent = "Not saved yet.";
      throw error;
    } finally {
      sending = false;
    }
    if (!stale()) await settle();
  };

  const play = async (i) => {
    if (playing !== null) return;
    playing = i;
    refresh();
    describe();
    const result = await player.play(i);
    playing = null;
    // An interrupted play (the page moved on) is reported too, with its shorter duration.
    unsent.push({ demo_index: i, duration_ms: result.duration_ms });
    if (stale()) {
      flush().catch(() => {});
      return;
    }
    if (result.complete) watched.add(i);
    last = i;
    refresh();
    describe();
    root.dataset.demoPlayed = String(watched.size);
    guard(flush);
  };

  refresh();
  describe();
  if (watched.size === total) await settle();
}

// The estimate, and a probe (the same board, between two demonstrations: the board
// draws the demonstrations seen so far, fetched again since a probe's come one by one).
async function estimate(step, stale) {
  return markPoints(step, stale, "estimate");
}

async function probe(step, stale) {
  return markPoints(step, stale, "probe");
}

// The marks of the estimate or probe on screen, kept in this browser until the server has
// acknowledged the answer, so a reload or the back button finds them again. One entry per
// participant, for the step it was made on: another step's marks are not restored.
const marksKey = () => `${storageKey()}:marks`;

function keptMarks(step, kind) {
  try {
    const kept = JSON.parse(browserStorage.get(marksKey()) || "null");
    if (kept && kept.index === step.index && kept.kind === kind && Array.isArray(kept.selected)) {
      return kept.selected.filter((index) => Number.isInteger(index));
    }
  } catch {
    // Unreadable: nothing to restore.
  }
  return [];
}

function keepMarks(step, kind, selected) {
  browserStorage.set(marksKey(), JSON.stringify({ index: step.index, kind, selected }));
}

async function markPoints(step, stale, kind) {
  const robot = step.robot;
  const count = $(`${kind}-count`);
  const button = $(`${kind}-submit`);
  const empty = $(`${kind}-empty`);
  const back = $(`${kind}-empty-back`);
  const confirm = $(`${kind}-empty-confirm`);
  const canvas = $(`${kind}-canvas`);
  // The board before (the previous probe's, the previous robot's) is not submitted again
  // as this one while this one comes, or when it could not be fetched.
  button.onclick = null;
  confirm.onclick = null;
  count.textContent = "";
  const closeConfirm = () => {
    empty.hidden = true;
    button.hidden = false;
  };
  closeConfirm();
  const [demos, queries] = await Promise.all([
    demonstrations(robot, kind === "probe"),
    api.get(`/api/robots/${robot}/queries`),
  ]);
  if (stale()) return;
  const describe = (selection) => {
    count.textContent = `${selection.length} of ${queries.points.length} points selected.`;
  };
  const board = new EstimateBoard(canvas, demos.robot, demos.demos, queries.points, (selection) => {
    if (!empty.hidden) closeConfirm();
    keepMarks(step, kind, selection);
    describe(selection);
  });
  active = board;
  board.restore(keptMarks(step, kind));
  describe(board.selection());

  const send = (selected) =>
    guard(
      async () => {
        // A probe's answer comes once the next demonstration is planned (or has fallen back).
        if (kind === "probe") count.textContent = "Preparing the next demonstration…";
        let result;
        try {
          result = await api.post(`/api/robots/${robot}/${kind}`, { selected });
        } catch (error) {
          if (!stale()) describe(selected);
          throw error;
        }
        browserStorage.remove(marksKey());
        render(result.step);
      },
      { button: selected.length ? button : confirm },
    );

  // An empty answer is a choice of its own: the focus goes to the way back, so a second
  // Space or Enter (or click where the button was) does not submit it.
  onPress(button, () => {
    const selected = board.selection();
    if (selected.length) {
      send(selected);
      return;
    }
    hideError();
    button.hidden = true;
    empty.hidden = false;
    back.focus();
  });
  onPress(back, () => {
    closeConfirm();
    canvas.focus();
  });
  onPress(confirm, () => {
    if (!board.selection().length) send([]);
  });
}

const OBJECT_POINTS = FACTS.game.object_reward;
const ROUND_POINTS = -FACTS.game.round_penalty;

async function collaboration(step, stale) {
  const robot = step.robot;
  const [demos, game] = await Promise.all([
    demonstrations(robot),
    api.get(`/api/robots/${robot}/game`),
  ]);
  if (stale()) return;
  const status = $("game-status");
  const next = $("game-next");
  const total = game.objects.length;
  next.hidden = true;
  // The team's running score, as the server's reward counts it at the end.
  const score = (remaining, rounds) => {
    const cleared = total - remaining;
    const points = OBJECT_POINTS * cleared + ROUND_POINTS * rounds;
    $("game-score").textContent =
      `Team score: ${points} (${cleared} object${cleared === 1 ? "" : "s"} × ${OBJECT_POINTS}, ` +
      `${rounds} round${rounds === 1 ? "" : "s"} × −${FACTS.game.round_penalty})`;
  };
  const finished = (rounds, reward) => {
    status.textContent = `The table is clear after ${rounds} round${rounds === 1 ? "" : "s"}. Team reward: ${reward} points.`;
    next.hidden = false;
    root.dataset.gameDone = "1";
    onPress(next, () => guard(resync, { button: next }));
  };
  const prompt = (round) => {
    status.textContent = `Round ${round}: click the object you want to take.`;
  };
  const pick = (objectId) => {
    board.enabled = false;
    guard(async () => {
      try {
        const answer = await api.post(`/api/robots/${robot}/game/moves`, { object_id: objectId });
        if (stale()) return;
        status.textContent = "You take your object…";
        await board.animatePick(answer.human, "human");
        if (answer.robot) {
          status.textContent = "The robot reaches for an object it can reach…";
          await board.animatePick(answer.robot, "robot");
        } else {
          status.textContent = "The robot cannot reach any object that is left; it waits.";
        }
        if (stale()) return;
        score(answer.remaining.length, answer.round);
        if (answer.done) {
          finished(answer.round, answer.reward);
        } else {
          board.enabled = true;
          prompt(answer.round + 1);
        }
      } catch (error) {
        board.enabled = true;
        throw error;
      }
    });
  };
  const board = new GameBoard($("game-canvas"), demos.robot, demos.demos, game, pick);
  active = board;
  delete root.dataset.gameDone;
  score(game.remaining.length, game.round);
  if (game.done) finished(game.round, game.reward);
  else prompt(game.round + 1);
}

async function survey(step) {
  const robot = step.robot;
  const form = $("survey-form");
  buildSurvey(form, robot, FACTS.likert);
  $("survey-feedback").textContent = "";
  const button = $("survey-submit");
  onPress(button, () =>
    guard(
      async () => {
        const { ratings, missing } = readSurvey(form);
        if (missing.length) {
          $("survey-feedback").textContent = "Please rate every statement (marked).";
          return;
        }
        const result = await api.post(`/api/robots/${robot}/survey`, { ratings });
        render(result.step);
      },
      { button },
    ),
  );
}

async function demographics() {
  const gender = $("gender");
  gender.onchange = () => {
    $("gender-self-label").hidden = gender.value !== "self-described";
  };
  const button = $("demographics-submit");
  onPress(button, () =>
    guard(
      async () => {
        const ageText = $("age").value.trim();
        const age = ageText === "" ? null : Number(ageText);
        if (age !== null && (!Number.isInteger(age) || age < 0 || age > 130)) {
          showError("Please enter your age as a whole number, or leave it empty.", null, null);
          return;
        }
        let genderValue = gender.value || null;
        if (genderValue === "self-described") genderValue = $("gender-self").value.trim() || null;
        const feedback = $("feedback").value.trim() || null;
        const result = await api.post("/api/demographics", { age, gender: genderValue, feedback });
        render(result.step);
      },
      { button },
    ),
  );
}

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
async function done() {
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
function screenedOut(info) {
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

const SCREENS = {
  instructions,
  calibration,
  probe,
  estimate,
  collaboration,
  survey,
  demographics,
  done,
};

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
  if (session) guard(resync);
});
// A board draws itself again whenever its canvas changes size (the window, the frame).
const boards = new ResizeObserver((entries) => {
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
