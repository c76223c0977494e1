// The stimuli page: per robot x condition, each demonstration animated as the participant's
// player shows it (the same drawing and the same pose at each moment, timed by the rAF
// timestamp) over the true reachable workspace, and the simulated belief after it.
import { poseAt } from "./player.js";
import { drawGrid, drawRobot, drawTable, drawTrace, makeView, setupCanvas } from "./scene.js";

function beliefColor(b) {
  const alpha = Math.min(1, Math.abs(b - 0.5) * 2);
  return b > 0.5 ? `rgba(27,108,168,${0.15 + 0.6 * alpha})` : null;
}

function panel(container, title) {
  const figure = document.createElement("figure");
  const canvas = document.createElement("canvas");
  const caption = document.createElement("figcaption");
  caption.className = "note";
  caption.textContent = title;
  figure.append(canvas, caption);
  container.append(figure);
  return { canvas, caption };
}

function drawScene(canvas, robot, demos, options) {
  const { ctx, width, height } = setupCanvas(canvas);
  const view = makeView(robot, demos, width, height);
  drawTable(ctx, view, robot);
  drawGrid(ctx, view, robot.grid, (i, j) => (robot.grid.reachable[i][j] ? "rgba(90, 100, 115, 0.22)" : null));
  if (options.belief) {
    drawGrid(ctx, view, robot.grid, (i, j) => beliefColor(options.belief[i][j]));
  }
  for (const q of robot.query_points) {
    const [px, py] = view.toPx([q.x, q.y]);
    ctx.strokeStyle = q.reachable ? "#2f7d32" : "#b3261e";
    ctx.lineWidth = 1.5;
    ctx.strokeRect(px - 3, py - 3, 6, 6);
  }
  for (const path of options.paths || []) drawTrace(ctx, view, path, { color: "#e07b39", dash: [] });
  if (options.pose) drawRobot(ctx, view, options.pose);
}

let animation = null;

function render(data, robotName, condition) {
  const container = document.getElementById("stim-panels");
  container.replaceChildren();
  if (animation) cancelAnimationFrame(animation);
  const robot = data.robots[robotName];
  const entry = robot.conditions[condition];
  // The adaptive condition's demonstrations are planned per participant: the note says
  // what is drawn in their place.
  const note = document.getElementById("stim-note");
  note.textContent = entry.note || "";
  note.hidden = !entry.note;
  const panels = entry.demos.map((demo, k) => {
    const iou = entry.grid_iou_after[k];
    const p = panel(container, `after demo ${k + 1}: simulated IoU ${iou.toFixed(2)} (grid)`);
    drawScene(p.canvas, robot, entry.demos, {
      belief: entry.beliefs[k],
      paths: entry.demos.slice(0, k + 1).map((d) => d.ee),
      pose: demo.frames[demo.frames.length - 1],
    });
    return p;
  });
  return { robot, entry, panels };
}

function play(state) {
  const { robot, entry, panels } = state;
  const caption = document.getElementById("stim-caption");
  let k = 0;
  let started = null;
  const step = (now) => {
    if (k >= entry.demos.length) {
      caption.textContent = "done";
      return;
    }
    const demo = entry.demos[k];
    if (started === null) started = now;
    const elapsed = (now - started) / 1000;
    const { pose, trail } = poseAt(demo, Math.min(elapsed, demo.duration_s));
    drawScene(panels[k].canvas, robot, entry.demos, {
      belief: k > 0 ? entry.beliefs[k - 1] : null,
      paths: [...entry.demos.slice(0, k).map((d) => d.ee), trail],
      pose,
    });
    caption.textContent = `demo ${k + 1} of ${entry.demos.length}`;
    if (elapsed >= demo.duration_s) {
      drawScene(panels[k].canvas, robot, entry.demos, {
        belief: entry.beliefs[k],
        paths: entry.demos.slice(0, k + 1).map((d) => d.ee),
        pose: demo.frames[demo.frames.length - 1],
      });
      k += 1;
      started = null;
    }
    animation = requestAnimationFrame(step);
  };
  animation = requestAnimationFrame(step);
}

async function start() {
  const root = document.getElementById("stimuli");
  if (!root) return;
  const error = document.getElementById("stim-error");
  let data;
  try {
    const response = await fetch(root.dataset.src, { credentials: "same-origin" });
    if (!response.ok) throw new Error(`${response.status} ${(await response.json()).detail}`);
    data = await response.json();
  } catch (exc) {
    error.hidden = false;
    error.textContent = `Could not load the stimuli: ${exc.message}`;
    return;
  }
  const robotSelect = document.getElementById("stim-robot");
  const conditionSelect = document.getElementById("stim-condition");
  for (const name of Object.keys(data.robots)) {
    const option = document.createElement("option");
    option.value = name;
    option.textContent = name;
    robotSelect.append(option);
  }
  let state = render(data, robotSelect.value, conditionSelect.value);
  const update = () => {
    state = render(data, robotSelect.value, conditionSelect.value);
  };
  robotSelect.addEventListener("change", update);
  conditionSelect.addEventListener("change", update);
  document.getElementById("stim-play").addEventListener("click", () => {
    update();
    play(state);
  });
  root.dataset.ready = "true";
}

start();
