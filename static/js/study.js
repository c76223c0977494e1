// The participant's page: reads the stored step from the server and renders it. The
// server owns the step; the page only ever shows what GET /api/session says, so a reload,
// a new tab or the back button lands on the stored step.

import { Api } from "./api.js";
import { EstimateBoard } from "./estimate.js";
import { GameBoard } from "./game.js";
import { DemoPlayer } from "./player.js";
import { buildSurvey, readSurvey } from "./survey.js";

const root = document.getElementById("study");
const entry = { ...root.dataset };
const api = new Api();
const $ = (id) => document.getElementById(id);
const MTURK_HOSTS = new Set(["www.mturk.com", "workersandbox.mturk.com"]);
const LABELS = {
  instructions: "Instructions",
  calibration: "watch the demonstrations",
  estimate: "where can it reach?",
  collaboration: "clear the table",
  survey: "your opinion",
  demographics: "About you",
  done: "Finished",
};

let session = null;
let active = null;

function randomId() {
  const bytes = new Uint8Array(16);
  crypto.getRandomValues(bytes);
  return Array.from(bytes, (b) => b.toString(16).padStart(2, "0")).join("");
}

// Direct participants get a random id kept in this browser, so a reload resumes.
function identity() {
  if (entry.source === "direct") {
    const key = `calib:direct-worker:${entry.mode}`;
    let id = localStorage.getItem(key);
    if (!id) {
      id = `direct-${randomId()}`;
      localStorage.setItem(key, id);
    }
    return { worker_id: id, assignment_id: id, hit_id: "" };
  }
  return { worker_id: entry.workerId, assignment_id: entry.assignmentId, hit_id: entry.hitId };
}

function storageKey() {
  const id = identity();
  return `calib:${entry.mode}:${entry.source}:${id.worker_id}:${id.assignment_id}`;
}

function show(name) {
  for (const section of root.querySelectorAll("[data-screen]")) {
    section.hidden = section.dataset.screen !== name;
  }
}

function hideError() {
  $("error").hidden = true;
}

// What the page observes goes to the server as events (best effort, never in the way).
function report(kind, data = {}) {
  if (!api.token) return;
  api.post("/api/events", { kind, data }).catch(() => {});
}

function showError(message, retry) {
  report("error_shown", { message: String(message).slice(0, 300) });
  $("error-text").textContent = message;
  $("error").hidden = false;
  $("error-retry").hidden = !retry;
  $("error-retry").onclick = () => {
    hideError();
    retry();
  };
}

async function resync() {
  session = await api.get("/api/session");
  render(session.step);
}

// Runs an action; a failure shows its message with a way on (retry, or the stored step).
async function guard(action, button = null) {
  if (button) button.disabled = true;
  hideError();
  try {
    await action();
  } catch (error) {
    if (error.status === 401) {
      sessionStorage.removeItem(storageKey());
      api.token = null;
      showError("Your session was not found. Press the button to continue where you were.", () =>
        location.reload(),
      );
    } else if (error.status === 409 && error.detail && error.detail.expected) {
      showError(`${error.message} Press the button to go to your current step.`, () =>
        guard(resync),
      );
    } else {
      showError(error.message, () => guard(action, button));
    }
  } finally {
    if (button) button.disabled = false;
  }
}

function blocked(title, text) {
  $("blocked-title").textContent = title;
  $("blocked-text").textContent = text;
  show("blocked");
}

function browserProblems() {
  const problems = [];
  const mobile = navigator.userAgentData
    ? navigator.userAgentData.mobile
    : /Mobi|Android|iPhone|iPad|iPod/i.test(navigator.userAgent);
  if (mobile || !window.matchMedia("(any-pointer: fine)").matches) {
    problems.push("This study needs a desktop or laptop computer with a mouse or touchpad.");
  }
  const width = Number(entry.minWidth);
  const height = Number(entry.minHeight);
  if (window.innerWidth < width || window.innerHeight < height) {
    problems.push(
      `Your browser window is ${window.innerWidth} × ${window.innerHeight} pixels; please make it at ` +
        `least ${width} × ${height} (maximise the window or zoom out), then press "Check again".`,
    );
  }
  return problems;
}

// Nothing is stored before the check passes: a worker sent to another device has not started.
function browserCheck(next) {
  const problems = browserProblems();
  if (!problems.length) {
    next();
    return;
  }
  $("check-text").textContent = problems.join(" ");
  show("check");
  const again = () => {
    if (browserProblems().length) {
      $("check-text").textContent = browserProblems().join(" ");
      return;
    }
    window.removeEventListener("resize", again);
    next();
  };
  $("check-again").onclick = again;
  window.addEventListener("resize", again);
}

function consent() {
  show("consent");
  const box = $("consent-box");
  const button = $("consent-button");
  box.onchange = () => {
    button.disabled = !box.checked;
  };
  button.onclick = () => guard(startSession, button);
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
  sessionStorage.setItem(storageKey(), created.token);
  localStorage.setItem(`${storageKey()}:consented`, "1");
  await resync();
}

function progress(step) {
  $("progress").hidden = false;
  const label = step.robot ? `Robot ${step.robot}: ${LABELS[step.kind]}` : LABELS[step.kind];
  $("progress-text").textContent = `Step ${step.index + 1} of ${step.total} · ${label}`;
  $("progress-fill").style.width = `${(100 * step.index) / (step.total - 1)}%`;
}

function render(step) {
  if (active && active.destroy) active.destroy();
  active = null;
  session.step = step;
  progress(step);
  if (!history.state || history.state.index !== step.index) {
    history.pushState({ index: step.index }, "");
  }
  for (const el of root.querySelectorAll("[data-robot-name]")) el.textContent = step.robot || "";
  show(step.kind);
  window.scrollTo(0, 0);
  const key = `${step.index}:${step.kind}`;
  root.dataset.step = key;
  delete root.dataset.ready;
  guard(async () => {
    await SCREENS[step.kind](step);
    // The screen is drawn and listening (tests and assistive tools wait for this).
    if (root.dataset.step === key) root.dataset.ready = key;
  });
}

// -- the steps ------------------------------------------------------------------------

async function instructions() {
  const { questions } = await api.get("/api/instructions");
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
  button.onclick = () =>
    guard(async () => {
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
      for (const fieldset of form.querySelectorAll("fieldset")) {
        fieldset.classList.toggle("missing", result.wrong.includes(fieldset.dataset.question));
      }
      $("quiz-feedback").textContent =
        "Some answers (marked) are not right. Please read the instructions again and correct them.";
    }, button);
}

async function calibration(step) {
  const robot = step.robot;
  const data = await api.get(`/api/robots/${robot}/demonstrations`);
  const player = new DemoPlayer($("demo-canvas"), data.robot, data.demos);
  const played = new Set(data.viewed);
  const buttons = $("demo-buttons");
  const next = $("calibration-next");
  const status = $("demo-status");
  let playing = false;
  next.hidden = true;
  active = { destroy: () => player.stop(), resize: () => player.resize() };

  const refresh = () => {
    buttons.replaceChildren();
    data.demos.forEach((demo, i) => {
      const button = document.createElement("button");
      button.type = "button";
      button.className = "demo-button";
      button.dataset.demo = String(i);
      const seen = played.has(i);
      button.textContent = `${seen ? "↻ Replay" : "▶ Play"} demonstration ${i + 1}`;
      button.disabled = playing || !(i === 0 || played.has(i - 1));
      if (seen) button.classList.add("seen");
      button.onclick = () => play(i);
      buttons.append(button);
    });
  };

  const report = (result) =>
    guard(async () => {
      await api.post(`/api/robots/${robot}/views`, {
        demo_index: result.index,
        duration_ms: result.duration_ms,
      });
      if (played.size === data.demos.length) {
        const current = await api.get("/api/session");
        session = current;
        if (current.step.index > step.index) {
          status.textContent = "You have watched every demonstration.";
          next.hidden = false;
          next.onclick = () => render(current.step);
        }
      }
    });

  const play = async (i) => {
    playing = true;
    refresh();
    status.textContent = `Playing demonstration ${i + 1} of ${data.demos.length}…`;
    const result = await player.play(i);
    playing = false;
    if (result.complete) played.add(i);
    const left = data.demos.length - played.size;
    status.textContent = left
      ? `Demonstration ${i + 1} finished. ${left} to go.`
      : "Saving…";
    refresh();
    root.dataset.demoPlayed = String(played.size);
    await report(result);
  };

  refresh();
  if (played.size < data.demos.length) {
    status.textContent = "Press a button to play a demonstration.";
  }
}

async function estimate(step) {
  const robot = step.robot;
  const [demos, queries] = await Promise.all([
    api.get(`/api/robots/${robot}/demonstrations`),
    api.get(`/api/robots/${robot}/queries`),
  ]);
  const count = $("estimate-count");
  const describe = (selection) => {
    count.textContent = `${selection.length} of ${queries.points.length} points selected.`;
  };
  const board = new EstimateBoard(
    $("estimate-canvas"),
    demos.robot,
    demos.demos,
    queries.points,
    (selection) => {
      confirmEmpty = false;
      describe(selection);
    },
  );
  active = board;
  describe([]);
  let confirmEmpty = false;
  const button = $("estimate-submit");
  button.onclick = () =>
    guard(async () => {
      const selected = board.selection();
      if (!selected.length && !confirmEmpty) {
        confirmEmpty = true;
        count.textContent =
          "You have not selected any point. Press the button again to submit an empty estimate.";
        return;
      }
      const result = await api.post(`/api/robots/${robot}/estimate`, { selected });
      render(result.step);
    }, button);
}

async function collaboration(step) {
  const robot = step.robot;
  const [demos, game] = await Promise.all([
    api.get(`/api/robots/${robot}/demonstrations`),
    api.get(`/api/robots/${robot}/game`),
  ]);
  const status = $("game-status");
  const next = $("game-next");
  next.hidden = true;
  const finished = (rounds, reward) => {
    status.textContent = `The table is clear after ${rounds} round${rounds === 1 ? "" : "s"}. Team reward: ${reward} points.`;
    next.hidden = false;
    root.dataset.gameDone = "1";
    next.onclick = () => guard(resync, next);
  };
  const prompt = (round) => {
    status.textContent = `Round ${round}: click the object you want to take.`;
  };
  const pick = (objectId) => {
    board.enabled = false;
    guard(async () => {
      try {
        const answer = await api.post(`/api/robots/${robot}/game/moves`, { object_id: objectId });
        status.textContent = "You take your object…";
        await board.animatePick(answer.human, "human");
        if (answer.robot) {
          status.textContent = "The robot takes an object it can reach…";
          await board.animatePick(answer.robot, "robot");
        } else {
          status.textContent = "The robot cannot reach any object that is left; it waits.";
        }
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
  if (game.done) finished(game.round, game.reward);
  else prompt(game.round + 1);
}

async function survey(step) {
  const robot = step.robot;
  const form = $("survey-form");
  buildSurvey(form, robot);
  $("survey-feedback").textContent = "";
  const button = $("survey-submit");
  button.onclick = () =>
    guard(async () => {
      const { ratings, missing } = readSurvey(form);
      if (missing.length) {
        $("survey-feedback").textContent = "Please rate every statement (marked).";
        return;
      }
      const result = await api.post(`/api/robots/${robot}/survey`, { ratings });
      render(result.step);
    }, button);
}

async function demographics() {
  const gender = $("gender");
  gender.onchange = () => {
    $("gender-self-label").hidden = gender.value !== "self-described";
  };
  const button = $("demographics-submit");
  button.onclick = () =>
    guard(async () => {
      const ageText = $("age").value.trim();
      const age = ageText === "" ? null : Number(ageText);
      if (age !== null && (!Number.isInteger(age) || age < 0 || age > 130)) {
        showError("Please enter your age as a whole number, or leave it empty.", null);
        return;
      }
      let genderValue = gender.value || null;
      if (genderValue === "self-described") genderValue = $("gender-self").value.trim() || null;
      const feedback = $("feedback").value.trim() || null;
      const result = await api.post("/api/demographics", { age, gender: genderValue, feedback });
      render(result.step);
    }, button);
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
    $("prolific-link").href = result.completion_url;
    $("prolific-line").hidden = false;
  }
}

const SCREENS = { instructions, calibration, estimate, collaboration, survey, demographics, done };

async function main() {
  if (entry.source === "mturk" && (!entry.workerId || !entry.assignmentId)) {
    blocked(
      "This link is incomplete",
      "The link lacks your worker or assignment ID. Please open the study from Mechanical Turk again.",
    );
    return;
  }
  const key = storageKey();
  api.token = sessionStorage.getItem(key);
  if (api.token) {
    try {
      await resync();
      return;
    } catch (error) {
      if (error.status !== 401) throw error;
      api.token = null;
      sessionStorage.removeItem(key);
    }
  }
  browserCheck(() => {
    if (localStorage.getItem(`${key}:consented`)) guard(startSession);
    else consent();
  });
}

window.addEventListener("popstate", () => {
  if (session) guard(resync);
});
let resized = null;
window.addEventListener("resize", () => {
  if (active && active.resize) active.resize();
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
