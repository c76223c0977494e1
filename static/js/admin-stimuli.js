// The stimuli page: per robot x condition (traversal: per draw of its pool), each
// demonstration animated as the participant's player shows it (the same drawing and the
// same pose at each moment, timed by the rAF timestamp) over the true reachable workspace,
// and the simulated belief after it; a table of every demo set's simulated figures.
import { adminCall } from "./admin-api.js";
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

// The demo set shown: the condition's, or for traversal the chosen draw of its pool.
function demoSet(robot, condition, draw) {
  const entry = robot.conditions[condition];
  return entry.draws && entry.draws[draw] ? entry.draws[draw] : entry;
}

function fixed(value, digits) {
  return value === null || value === undefined ? "–" : value.toFixed(digits);
}

const COLUMNS = [
  "condition",
  "draw",
  "seed",
  "iou",
  "iou_queries",
  "reward",
  "percentile_iou",
  "percentile_iou_queries",
  "percentile_reward",
];
const MEASURE_NAMES = { iou: "grid IoU", iou_queries: "query-point IoU", reward: "expected reward" };

function renderFigures(data, robotName) {
  const robot = data.robots[robotName];
  const body = document.querySelector("#stim-figures tbody");
  body.replaceChildren(
    ...robot.figures.map((f) => {
      const row = document.createElement("tr");
      row.dataset.condition = f.condition;
      if (f.draw !== null) row.dataset.draw = String(f.draw);
      const cells = [
        f.condition,
        f.draw === null ? "–" : String(f.draw),
        f.seed === null ? "–" : String(f.seed),
        fixed(f.iou, 3),
        fixed(f.iou_queries, 3),
        fixed(f.reward, 3),
        fixed(f.percentile_iou, 1),
        fixed(f.percentile_iou_queries, 1),
        fixed(f.percentile_reward, 1),
      ];
      for (const [k, text] of cells.entries()) {
        const cell = document.createElement("td");
        cell.className = COLUMNS[k];
        cell.textContent = text;
        row.append(cell);
      }
      return row;
    }),
  );
  // (A study without the traversal condition has no pool to place.)
  const traversal = robot.conditions.traversal;
  const pool = document.getElementById("stim-pool");
  pool.hidden = !traversal;
  if (!traversal) return;
  const ref = traversal.reference && traversal.reference.iou;
  if (traversal.pool && ref && ref.se !== null) {
    const check = traversal.pool.check;
    const parts = Object.entries(MEASURE_NAMES).map(([key, label]) => {
      const mine = traversal.pool[key];
      const theirs = traversal.reference[key];
      const where = check[key].within ? "within" : "outside";
      return (
        `${label} ${fixed(mine.mean, 3)} against ${fixed(theirs.mean, 3)} ` +
        `(${check[key].deviation_se >= 0 ? "+" : ""}${fixed(check[key].deviation_se, 1)} SE, ${where})`
      );
    });
    pool.textContent =
      `Traversal pool of ${traversal.pool.n_draws} draws against its ${ref.n} reference seeds ` +
      `(means; ± 2 SE of the reference is "within"; only the grid IoU warns): ${parts.join("; ")}.`;
  } else {
    pool.textContent = "This stimulus set has one traversal draw (schema 1): no pool figures.";
  }
}

function fillDraws(data, robotName) {
  const select = document.getElementById("stim-draw");
  const traversal = data.robots[robotName].conditions.traversal;
  const draws = (traversal && traversal.draws) || [];
  select.replaceChildren(
    ...draws.map((d) => {
      const option = document.createElement("option");
      option.value = String(d.draw);
      option.textContent = `${d.draw} (seed ${d.seed})`;
      return option;
    }),
  );
}

function render(data, robotName, condition, draw) {
  const container = document.getElementById("stim-panels");
  container.replaceChildren();
  if (animation) cancelAnimationFrame(animation);
  const robot = data.robots[robotName];
  const entry = demoSet(robot, condition, draw);
  document.getElementById("stim-draw-label").hidden = condition !== "traversal";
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
    data = await adminCall("GET", root.dataset.src);
  } catch (exc) {
    error.hidden = false;
    error.textContent = `Could not load the stimuli: ${exc.message}`;
    return;
  }
  const robotSelect = document.getElementById("stim-robot");
  const conditionSelect = document.getElementById("stim-condition");
  const drawSelect = document.getElementById("stim-draw");
  for (const name of Object.keys(data.robots)) {
    const option = document.createElement("option");
    option.value = name;
    option.textContent = name;
    robotSelect.append(option);
  }
  const warnings = document.getElementById("stim-warnings");
  warnings.replaceChildren(
    ...data.warnings.map((text) => {
      const item = document.createElement("li");
      item.textContent = text;
      return item;
    }),
  );
  warnings.hidden = data.warnings.length === 0;
  const chosen = () => render(data, robotSelect.value, conditionSelect.value, Number(drawSelect.value || 0));
  fillDraws(data, robotSelect.value);
  renderFigures(data, robotSelect.value);
  let state = chosen();
  const update = () => {
    state = chosen();
  };
  robotSelect.addEventListener("change", () => {
    fillDraws(data, robotSelect.value);
    renderFigures(data, robotSelect.value);
    update();
  });
  conditionSelect.addEventListener("change", update);
  drawSelect.addEventListener("change", update);
  document.getElementById("stim-play").addEventListener("click", () => {
    update();
    play(state);
  });
  root.dataset.ready = "true";
}

start();
