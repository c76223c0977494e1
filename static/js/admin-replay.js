// The participant page's game replay, drawn as the participant's board drew it (the same
// table, robot and objects, from scene.js and game.js), round by round; objects the robot
// can reach carry a ring. Data from the page's data-replay.
import { drawGameObject } from "./game.js";
import { drawRobot, drawTable, makeView, setupCanvas } from "./scene.js";

const STEP_MS = 900;

function draw(canvas, game, roundsShown) {
  const { ctx, width, height } = setupCanvas(canvas);
  ctx.clearRect(0, 0, width, height);
  if (!game || !game.objects.length || !game.geometry || !game.demos.length) {
    ctx.fillStyle = "#5b6673";
    ctx.fillText("No game data for this robot.", 16, 24);
    return "";
  }
  const view = makeView(game.geometry, game.demos, width, height);
  drawTable(ctx, view, game.geometry);
  drawRobot(ctx, view, game.demos[0].frames[0]);
  const taken = new Map();
  game.moves.slice(0, roundsShown).forEach((m) => {
    taken.set(m.human, `you, round ${m.round}`);
    if (m.robot) taken.set(m.robot, `robot, round ${m.round}`);
  });
  for (const o of game.objects) {
    const at = view.toPx([o.x, o.y]);
    drawGameObject(ctx, o, at, taken.has(o.id) ? 0.25 : 1);
    if (o.reachable) {
      ctx.strokeStyle = "#2f7d32";
      ctx.lineWidth = 2;
      ctx.beginPath();
      ctx.arc(at[0], at[1], 19, 0, 2 * Math.PI);
      ctx.stroke();
    }
    ctx.fillStyle = "#1d232b";
    ctx.font = "12px system-ui, sans-serif";
    ctx.fillText(`${o.id}${taken.has(o.id) ? ` · ${taken.get(o.id)}` : ""}`, at[0] + 22, at[1] + 4);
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
