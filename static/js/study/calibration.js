// A robot's demonstrations: each played to its end (the first, then each after the one
// before), each view acknowledged by the server, which then says whether the robot is done.

import { DemoPlayer } from "../player.js";
import { $, api, demonstrations, guard, onPress, render, root, sleep, state } from "./page.js";

// How often a view report the server calls too soon is sent again before it is an error.
const TOO_SOON_TRIES = 8;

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

export async function calibration(step, stale) {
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
  state.active = { canvas, destroy: () => player.stop(), resize: () => player.resize() };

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
    state.session = current;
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
