// The participant page's estimates: per robot, the query points as the participant answered
// them, drawn over the true reachable workspace with the study's own scene (scene.js: the
// same table, robot and view as the participant's board). Ground truth from the page's
// data-estimates, which only the researcher's pages carry.
import { drawGrid, drawRobot, drawTable, makeView, setupCanvas } from "./scene.js";

const RADIUS = 7;
const WORKSPACE = "rgba(47, 125, 50, 0.16)";

// What a query point is: selected or not, against the ground truth.
export const KINDS = {
  hit: "selected & reachable",
  false_alarm: "selected & unreachable",
  miss: "missed reachable",
  rejection: "correctly unselected",
};

export function kindOf(selected, reachable) {
  if (selected) return reachable ? "hit" : "false_alarm";
  return reachable ? "miss" : "rejection";
}

// One point of a kind: filled for a selected point, hollow for an unselected one; a cross
// on a wrong selection, a thick ring on a miss (told apart without colour too).
export function drawPoint(ctx, kind, x, y, radius = RADIUS) {
  ctx.save();
  ctx.beginPath();
  ctx.arc(x, y, kind === "rejection" ? radius - 2 : radius, 0, 2 * Math.PI);
  if (kind === "hit") {
    ctx.fillStyle = "#2f7d32";
    ctx.fill();
  } else if (kind === "false_alarm") {
    ctx.fillStyle = "#b3261e";
    ctx.fill();
    const d = radius * 0.5;
    ctx.strokeStyle = "#ffffff";
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.moveTo(x - d, y - d);
    ctx.lineTo(x + d, y + d);
    ctx.moveTo(x + d, y - d);
    ctx.lineTo(x - d, y + d);
  } else if (kind === "miss") {
    ctx.fillStyle = "#ffffff";
    ctx.fill();
    ctx.strokeStyle = "#d08300";
    ctx.lineWidth = 3;
  } else {
    ctx.fillStyle = "#ffffff";
    ctx.fill();
    ctx.strokeStyle = "#8793a0";
    ctx.lineWidth = 1.5;
  }
  ctx.stroke();
  ctx.restore();
}

function drawLegend(root) {
  for (const item of root.querySelectorAll(".estimate-legend li")) {
    const canvas = item.querySelector("canvas");
    const ctx = canvas.getContext("2d");
    ctx.clearRect(0, 0, canvas.width, canvas.height);
    if (item.dataset.kind === "workspace") {
      ctx.fillStyle = "#e9dcc4";
      ctx.fillRect(0, 0, canvas.width, canvas.height);
      ctx.fillStyle = WORKSPACE;
      ctx.fillRect(0, 0, canvas.width, canvas.height);
    } else {
      drawPoint(ctx, item.dataset.kind, canvas.width / 2, canvas.height / 2, 7);
    }
  }
}

function countsOf(entry) {
  const selected = new Set(entry.selected);
  const counts = { hit: 0, false_alarm: 0, miss: 0, rejection: 0 };
  for (const q of entry.query_points) counts[kindOf(selected.has(q.index), q.reachable)] += 1;
  return counts;
}

function draw(canvas, entry) {
  const { ctx, width, height } = setupCanvas(canvas);
  ctx.clearRect(0, 0, width, height);
  if (!entry.geometry || !entry.demos.length || !entry.query_points.length) {
    ctx.fillStyle = "#5b6673";
    ctx.fillText("No ground truth for this robot.", 16, 24);
    return;
  }
  const view = makeView(entry.geometry, entry.demos, width, height);
  drawTable(ctx, view, entry.geometry);
  if (entry.grid) {
    drawGrid(ctx, view, entry.grid, (i, j) => (entry.grid.reachable[i][j] ? WORKSPACE : null));
  }
  drawRobot(ctx, view, entry.demos[0].frames[0], { faded: true });
  const selected = new Set(entry.selected);
  const points = [];
  for (const q of entry.query_points) {
    const [px, py] = view.toPx([q.x, q.y]);
    const kind = kindOf(selected.has(q.index), q.reachable);
    drawPoint(ctx, kind, px, py);
    points.push({ index: q.index, kind, px: Math.round(px * 10) / 10, py: Math.round(py * 10) / 10 });
  }
  // For tests and assistive tools: what each point is and where it was drawn.
  canvas.dataset.points = JSON.stringify(points);
}

function caption(robot, entry, counts) {
  const iou = entry.iou === null || entry.iou === undefined ? "–" : entry.iou.toFixed(3);
  const parts = Object.entries(KINDS).map(([kind, label]) => `${counts[kind]} ${label}`);
  const stored = entry.iou === null ? " (no estimate stored)" : "";
  return { title: `Robot ${robot}: IoU ${iou}${stored}`, detail: parts.join(" · ") };
}

function start() {
  const root = document.getElementById("estimates");
  if (!root) return;
  let data;
  try {
    data = JSON.parse(root.dataset.estimates || "{}");
  } catch {
    data = {};
  }
  drawLegend(root);
  const container = document.getElementById("estimate-panels");
  const drawn = [];
  for (const [robot, entry] of Object.entries(data)) {
    const figure = document.createElement("figure");
    figure.className = "estimate";
    figure.dataset.robot = robot;
    const canvas = document.createElement("canvas");
    canvas.setAttribute("role", "img");
    const counts = countsOf(entry);
    const text = caption(robot, entry, counts);
    canvas.setAttribute("aria-label", `${text.title}. ${text.detail}`);
    canvas.dataset.counts = JSON.stringify(counts);
    const figcaption = document.createElement("figcaption");
    const title = document.createElement("strong");
    title.className = "estimate-iou";
    title.textContent = text.title;
    const detail = document.createElement("span");
    detail.className = "note";
    detail.textContent = text.detail;
    figcaption.append(title, document.createElement("br"), detail);
    figure.append(figcaption, canvas);
    container.append(figure);
    drawn.push([canvas, entry]);
  }
  const redraw = () => drawn.forEach(([canvas, entry]) => draw(canvas, entry));
  redraw();
  window.addEventListener("resize", redraw);
  root.dataset.ready = "true";
}

start();
