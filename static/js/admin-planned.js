// The participant page's planned demonstrations (the adaptive condition): each one played
// with the study's own player (player.js, on scene.js's table and robot, fitted to the
// demonstrations the participant was served, so the robot sits where their board drew it),
// with the probe it followed drawn over the query points (filled: selected; the kinds of
// the estimates' drawing, against the ground truth). Data from the page's data-planned.
import { drawPoint, kindOf } from "./admin-estimates.js";
import { DemoPlayer } from "./player.js";

class PlannedPlayer extends DemoPlayer {
  constructor(canvas, entry, planned) {
    // Only the demonstrations served are drawn: the view fits them all.
    const demos = entry.demos.slice();
    if (planned.demo) demos[planned.demo_index] = planned.demo;
    super(canvas, entry.geometry, demos);
    this.entry = entry;
    this.planned = planned;
    this.drawPoints();
  }

  draw(demo, t) {
    super.draw(demo, t);
    this.drawPoints();
  }

  still(index = null) {
    super.still(index);
    this.drawPoints();
  }

  // The probe's answers over the query points (also before the constructor's end, when
  // the player's first still() runs: then nothing yet).
  drawPoints() {
    if (!this.entry || !this.ctx) return;
    const selected = new Set((this.planned.probe && this.planned.probe.selected) || []);
    const points = [];
    for (const q of this.entry.query_points) {
      const [px, py] = this.view.toPx([q.x, q.y]);
      const kind = kindOf(selected.has(q.index), q.reachable);
      drawPoint(this.ctx, kind, px, py, 5);
      points.push({ index: q.index, kind, selected: selected.has(q.index) });
    }
    this.canvas.dataset.points = JSON.stringify(points);
  }
}

function start() {
  const root = document.getElementById("planned");
  if (!root) return;
  let data;
  try {
    data = JSON.parse(root.dataset.planned || "{}");
  } catch {
    data = {};
  }
  const players = [];
  for (const figure of root.querySelectorAll("figure.planned-demo")) {
    const entry = data[figure.dataset.robot];
    const index = Number(figure.dataset.demo);
    const planned = entry && entry.planned_demos.find((d) => d.demo_index === index);
    const canvas = figure.querySelector("canvas");
    const button = figure.querySelector(".planned-play");
    const state = figure.querySelector(".planned-state");
    if (!entry || !planned || !planned.demo || !entry.geometry || !entry.demos.length) {
      button.disabled = true;
      state.textContent = "no demonstration to play";
      continue;
    }
    const player = new PlannedPlayer(canvas, entry, planned);
    player.still(index);
    players.push([player, index]);
    button.addEventListener("click", async () => {
      for (const [other] of players) if (other !== player) other.stop();
      figure.dataset.playing = "true";
      state.textContent = "playing…";
      const result = await player.play(index);
      figure.dataset.playing = "false";
      if (result.complete) {
        figure.dataset.played = "true";
        state.textContent = `played (${(result.duration_ms / 1000).toFixed(1)} s)`;
      } else {
        state.textContent = "stopped";
      }
    });
  }
  window.addEventListener("resize", () => {
    for (const [player, index] of players) {
      player.resize();
      player.still(index);
    }
  });
  root.dataset.ready = "true";
}

start();
