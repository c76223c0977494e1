// The participant page's game replay: the table's objects (filled when the robot can
// reach them) and, round by round, who took what. Data from the page's data-replay.
import { setupCanvas, workspaceTransform } from "./admin-canvas.js";

const STEP_MS = 900;

function bounds(objects) {
  const xs = objects.map((o) => o.x);
  const ys = objects.map((o) => o.y);
  const pad = 0.05;
  return { x: [Math.min(...xs) - pad, Math.max(...xs) + pad], y: [Math.min(0, ...ys) - pad, Math.max(...ys) + pad] };
}

function draw(canvas, game, roundsShown) {
  const width = 480;
  const height = 320;
  const ctx = setupCanvas(canvas, width, height);
  ctx.clearRect(0, 0, width, height);
  if (!game || !game.objects.length) {
    ctx.fillStyle = "#5b6673";
    ctx.fillText("No game data for this robot.", 16, 24);
    return "";
  }
  const t = workspaceTransform(bounds(game.objects), width, height, 36);
  const [bx, by] = t.toPx(0, 0);
  ctx.fillStyle = "#1d232b";
  ctx.fillRect(bx - 10, by - 4, 20, 8);
  const taken = new Map();
  game.moves.slice(0, roundsShown).forEach((m) => {
    taken.set(m.human, `H${m.round}`);
    if (m.robot) taken.set(m.robot, `R${m.round}`);
  });
  for (const o of game.objects) {
    const [px, py] = t.toPx(o.x, o.y);
    ctx.beginPath();
    ctx.arc(px, py, 13, 0, 2 * Math.PI);
    ctx.globalAlpha = taken.has(o.id) ? 0.3 : 1;
    if (o.reachable) {
      ctx.fillStyle = o.color || "#1b6ca8";
      ctx.fill();
    } else {
      ctx.lineWidth = 3;
      ctx.strokeStyle = o.color || "#1b6ca8";
      ctx.stroke();
    }
    ctx.globalAlpha = 1;
    ctx.fillStyle = "#1d232b";
    ctx.font = "12px system-ui, sans-serif";
    ctx.fillText(`${o.id}${taken.has(o.id) ? ` · ${taken.get(o.id)}` : ""}`, px + 16, py + 4);
  }
  const move = game.moves[roundsShown - 1];
  if (!move) return `${game.moves.length} round(s) played`;
  return `round ${move.round}: participant took ${move.human}, robot ${move.robot ? `took ${move.robot}` : "did nothing"}`;
}

function start() {
  const root = document.getElementById("replay");
  if (!root) return;
  let data;
  try {
    data = JSON.parse(root.dataset.replay || "{}");
  } catch {
    data = {};
  }
  const select = document.getElementById("replay-robot");
  const canvas = document.getElementById("replay-canvas");
  const caption = document.getElementById("replay-caption");
  const play = document.getElementById("replay-play");
  for (const robot of Object.keys(data)) {
    const option = document.createElement("option");
    option.value = robot;
    option.textContent = robot;
    select.append(option);
  }
  let timer = null;
  const show = (rounds) => {
    const game = data[select.value];
    caption.textContent = draw(canvas, game, rounds);
  };
  const stop = () => {
    if (timer) clearInterval(timer);
    timer = null;
  };
  select.addEventListener("change", () => {
    stop();
    const game = data[select.value];
    show(game ? game.moves.length : 0);
  });
  play.addEventListener("click", () => {
    stop();
    const game = data[select.value];
    if (!game) return;
    let rounds = 0;
    show(rounds);
    timer = setInterval(() => {
      rounds += 1;
      show(rounds);
      if (rounds >= game.moves.length) stop();
    }, STEP_MS);
  });
  const first = Object.keys(data)[0];
  if (first) show(data[first].moves.length);
  root.dataset.ready = "true";
}

start();
