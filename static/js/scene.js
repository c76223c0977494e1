// Drawing the table seen from above: the workspace frame has its origin at the robot's
// base, x to the right and y away from the robot, so the robot sits at the bottom.

export function setupCanvas(canvas) {
  const ratio = window.devicePixelRatio || 1;
  const rect = canvas.getBoundingClientRect();
  const width = Math.max(1, rect.width);
  const height = Math.max(1, rect.height);
  const pixelWidth = Math.round(width * ratio);
  const pixelHeight = Math.round(height * ratio);
  if (canvas.width !== pixelWidth || canvas.height !== pixelHeight) {
    canvas.width = pixelWidth;
    canvas.height = pixelHeight;
  }
  const ctx = canvas.getContext("2d");
  ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
  return { ctx, width, height };
}

// The robot's body seen from above. A robot whose stimuli carry its body (the PR2: base,
// torso, head and tucked left arm, the same shapes the planner keeps its arm clear of)
// is drawn from those shapes. Otherwise, from what the demonstrations show: the base sits
// at the origin and the arm's first display point (the same in every frame) is where the
// arm is mounted. A planar arm is mounted on its base. An arm mounted away from the
// origin hangs on a torso centred between the shoulders, on a base whose front edge is
// the near edge of the table (the base stands at the table).
function robotBody(geometry, demos) {
  const [mx, my] = demos[0].frames[0][0];
  if (Array.isArray(geometry.body) && geometry.body.length) {
    return { mount: [mx, my], torso: null, base: null, shapes: geometry.body };
  }
  if (Math.hypot(mx, my) < 1e-6) return { mount: [mx, my], torso: null, base: null };
  const half = Math.max(geometry.workspace.y[0], Math.abs(mx), Math.abs(my));
  return {
    mount: [mx, my],
    torso: { center: [0, my], radius: Math.abs(mx) },
    base: { x: [-half, half], y: [-half, half] },
  };
}

// The corners of a body shape's extent (for fitting the view).
function shapeExtent(shape) {
  if (shape.type === "box") return [[shape.x[0], shape.y[0]], [shape.x[1], shape.y[1]]];
  const r = shape.radius;
  return [
    [Math.min(shape.a[0], shape.b[0]) - r, Math.min(shape.a[1], shape.b[1]) - r],
    [Math.max(shape.a[0], shape.b[0]) + r, Math.max(shape.a[1], shape.b[1]) + r],
  ];
}

// The world-to-pixel map: the workspace rectangle, the robot's body and every demonstrated
// pose fit, with a margin, so the same robot is drawn at the same place on every step.
export function makeView(geometry, demos, width, height) {
  const xs = [...geometry.workspace.x, 0];
  const ys = [...geometry.workspace.y, 0];
  for (const demo of demos) {
    for (const frame of demo.frames) {
      for (const [x, y] of frame) {
        xs.push(x);
        ys.push(y);
      }
    }
  }
  const body = robotBody(geometry, demos);
  if (body.base) {
    xs.push(...body.base.x);
    ys.push(...body.base.y);
  }
  for (const shape of body.shapes || []) {
    for (const [x, y] of shapeExtent(shape)) {
      xs.push(x);
      ys.push(y);
    }
  }
  let x0 = Math.min(...xs);
  let x1 = Math.max(...xs);
  let y0 = Math.min(...ys);
  let y1 = Math.max(...ys);
  const pad = 0.06 * Math.max(x1 - x0, y1 - y0);
  x0 -= pad;
  x1 += pad;
  y0 -= pad;
  y1 += pad;
  const scale = Math.min(width / (x1 - x0), height / (y1 - y0));
  const ox = (width - (x1 - x0) * scale) / 2;
  const oy = (height - (y1 - y0) * scale) / 2;
  return {
    scale,
    width,
    height,
    body,
    toPx: ([x, y]) => [ox + (x - x0) * scale, oy + (y1 - y) * scale],
  };
}

export function drawTable(ctx, view, geometry) {
  ctx.clearRect(0, 0, view.width, view.height);
  ctx.fillStyle = "#eef1f5";
  ctx.fillRect(0, 0, view.width, view.height);
  const [ax, ay] = view.toPx([geometry.workspace.x[0], geometry.workspace.y[1]]);
  const [bx, by] = view.toPx([geometry.workspace.x[1], geometry.workspace.y[0]]);
  ctx.fillStyle = "#e9dcc4";
  ctx.strokeStyle = "#a8916b";
  ctx.lineWidth = 2;
  ctx.fillRect(ax, ay, bx - ax, by - ay);
  ctx.strokeRect(ax, ay, bx - ax, by - ay);
}

const BODY = "#5b6575";
const LINK = "#39465a";
const HAND = "#2f6fdb";
const LINK_PX = 9;

// The robot in one pose (its display points, mount to hand): body, links, joints, hand.
export function drawRobot(ctx, view, pose, { faded = false } = {}) {
  const { body } = view;
  const px = pose.map((p) => view.toPx(p));
  ctx.save();
  ctx.globalAlpha = faded ? 0.35 : 1;
  if (body.base) {
    const [ax, ay] = view.toPx([body.base.x[0], body.base.y[1]]);
    const [bx, by] = view.toPx([body.base.x[1], body.base.y[0]]);
    ctx.fillStyle = "#aab3c0";
    ctx.strokeStyle = BODY;
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.roundRect(ax, ay, bx - ax, by - ay, 0.12 * (bx - ax));
    ctx.fill();
    ctx.stroke();
  }
  for (const [i, shape] of (body.shapes || []).entries()) {
    ctx.fillStyle = i === 0 ? "#aab3c0" : BODY;
    ctx.strokeStyle = BODY;
    if (shape.type === "box") {
      const [ax, ay] = view.toPx([shape.x[0], shape.y[1]]);
      const [bx, by] = view.toPx([shape.x[1], shape.y[0]]);
      ctx.lineWidth = 2;
      ctx.beginPath();
      ctx.roundRect(ax, ay, bx - ax, by - ay, 0.08 * Math.min(bx - ax, by - ay));
      ctx.fill();
      ctx.stroke();
    } else {
      const [ax, ay] = view.toPx(shape.a);
      const [bx, by] = view.toPx(shape.b);
      ctx.lineCap = "round";
      ctx.lineWidth = 2 * shape.radius * view.scale;
      ctx.strokeStyle = "#7d8797";
      ctx.beginPath();
      ctx.moveTo(ax, ay);
      ctx.lineTo(bx + 0.01, by);
      ctx.stroke();
    }
  }
  if (body.torso) {
    const [tx, ty] = view.toPx(body.torso.center);
    ctx.fillStyle = BODY;
    ctx.beginPath();
    ctx.arc(tx, ty, body.torso.radius * view.scale, 0, 2 * Math.PI);
    ctx.fill();
  }
  const [mx, my] = px[0];
  ctx.fillStyle = BODY;
  ctx.beginPath();
  ctx.arc(mx, my, body.torso || body.shapes ? LINK_PX : 2 * LINK_PX, 0, 2 * Math.PI);
  ctx.fill();
  ctx.lineCap = "round";
  ctx.lineJoin = "round";
  ctx.strokeStyle = LINK;
  ctx.lineWidth = LINK_PX;
  ctx.beginPath();
  px.forEach(([x, y], i) => (i === 0 ? ctx.moveTo(x, y) : ctx.lineTo(x, y)));
  ctx.stroke();
  ctx.fillStyle = "#ffffff";
  for (const [x, y] of px.slice(0, -1)) {
    ctx.beginPath();
    ctx.arc(x, y, 4, 0, 2 * Math.PI);
    ctx.fill();
  }
  const [hx, hy] = px[px.length - 1];
  ctx.fillStyle = HAND;
  ctx.beginPath();
  ctx.arc(hx, hy, 7, 0, 2 * Math.PI);
  ctx.fill();
  ctx.restore();
}

export function drawTrace(ctx, view, points, { color = "rgba(47, 111, 219, 0.75)", dash = [6, 5] } = {}) {
  if (points.length < 2) return;
  ctx.save();
  ctx.strokeStyle = color;
  ctx.lineWidth = 3;
  ctx.setLineDash(dash);
  ctx.beginPath();
  points.forEach((p, i) => {
    const [x, y] = view.toPx(p);
    if (i === 0) ctx.moveTo(x, y);
    else ctx.lineTo(x, y);
  });
  ctx.stroke();
  ctx.restore();
}

// A grid over the table (the researcher's views: ground truth, a belief): each cell
// (x[i], y[j]) filled with colorOf(i, j), or left empty when that gives null.
export function drawGrid(ctx, view, grid, colorOf) {
  const nx = grid.x.length;
  const ny = grid.y.length;
  if (!nx || !ny) return;
  const dx = nx > 1 ? grid.x[1] - grid.x[0] : 0.01;
  const dy = ny > 1 ? grid.y[1] - grid.y[0] : 0.01;
  const w = Math.abs(dx * view.scale) + 0.5;
  const h = Math.abs(dy * view.scale) + 0.5;
  for (let i = 0; i < nx; i += 1) {
    for (let j = 0; j < ny; j += 1) {
      const color = colorOf(i, j);
      if (!color) continue;
      const [px, py] = view.toPx([grid.x[i] - dx / 2, grid.y[j] + dy / 2]);
      ctx.fillStyle = color;
      ctx.fillRect(px, py, w, h);
    }
  }
}

// Where the pointer is, in CSS pixels of the canvas.
export function pointerPosition(canvas, event) {
  const rect = canvas.getBoundingClientRect();
  return [event.clientX - rect.left, event.clientY - rect.top];
}

// For assistive tools and tests: what can be clicked, in CSS pixels of the canvas.
export function publishTargets(canvas, targets) {
  canvas.dataset.targets = JSON.stringify(
    targets.map((t) => ({ ...t, px: Math.round(t.px * 10) / 10, py: Math.round(t.py * 10) / 10 })),
  );
}

// Keyboard navigation among targets drawn on a canvas: the nearest target in the
// direction of the arrow key, from the current one (in CSS pixels).
const DIRECTIONS = { ArrowLeft: [-1, 0], ArrowRight: [1, 0], ArrowUp: [0, -1], ArrowDown: [0, 1] };

export function nextTarget(targets, current, key) {
  const direction = DIRECTIONS[key];
  if (!direction || !targets.length) return current;
  const from = targets.find((t) => t.key === current);
  if (!from) return targets[0].key;
  let best = current;
  let bestScore = Infinity;
  for (const t of targets) {
    const dx = t.px - from.px;
    const dy = t.py - from.py;
    const along = dx * direction[0] + dy * direction[1];
    if (along <= 0.5) continue;
    const across = Math.abs(dx * direction[1] - dy * direction[0]);
    const score = along + 2 * across;
    if (score < bestScore) {
      bestScore = score;
      best = t.key;
    }
  }
  return best;
}

export function drawFocus(ctx, px, py, radius) {
  ctx.save();
  ctx.strokeStyle = "#f0a500";
  ctx.lineWidth = 3;
  ctx.setLineDash([4, 3]);
  ctx.beginPath();
  ctx.arc(px, py, radius, 0, 2 * Math.PI);
  ctx.stroke();
  ctx.restore();
}

// A board's canvas handlers: a click, a pointer move and a key go to the board's
// click(), move() and key(), and losing focus redraws it. Returns what removes them.
export function listen(canvas, board) {
  const handlers = {
    click: (event) => board.click(event),
    mousemove: (event) => board.move(event),
    keydown: (event) => board.key(event),
    blur: () => board.draw(),
  };
  for (const [type, handler] of Object.entries(handlers)) {
    canvas.addEventListener(type, handler);
  }
  return () => {
    for (const [type, handler] of Object.entries(handlers)) {
      canvas.removeEventListener(type, handler);
    }
  };
}
