// Drawing helpers shared by the dashboard's canvases: a workspace-to-pixel transform
// (x right, y away from the robot = up) on a canvas scaled by devicePixelRatio.

export function setupCanvas(canvas, cssWidth, cssHeight) {
  const ratio = window.devicePixelRatio || 1;
  canvas.style.width = `${cssWidth}px`;
  canvas.style.height = `${cssHeight}px`;
  canvas.width = Math.round(cssWidth * ratio);
  canvas.height = Math.round(cssHeight * ratio);
  const ctx = canvas.getContext("2d");
  ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
  return ctx;
}

export function workspaceTransform(workspace, cssWidth, cssHeight, margin = 16) {
  const [x0, x1] = workspace.x;
  const [y0, y1] = workspace.y;
  const scale = Math.min((cssWidth - 2 * margin) / (x1 - x0), (cssHeight - 2 * margin) / (y1 - y0));
  const offsetX = (cssWidth - scale * (x1 - x0)) / 2;
  const offsetY = (cssHeight - scale * (y1 - y0)) / 2;
  return {
    scale,
    toPx: (x, y) => [offsetX + (x - x0) * scale, cssHeight - offsetY - (y - y0) * scale],
  };
}

export function drawGrid(ctx, grid, transform, colorOf) {
  const nx = grid.x.length;
  const ny = grid.y.length;
  if (!nx || !ny) return;
  const dx = nx > 1 ? grid.x[1] - grid.x[0] : 0.01;
  const dy = ny > 1 ? grid.y[1] - grid.y[0] : 0.01;
  const w = Math.abs(dx * transform.scale) + 0.5;
  const h = Math.abs(dy * transform.scale) + 0.5;
  for (let i = 0; i < nx; i += 1) {
    for (let j = 0; j < ny; j += 1) {
      const color = colorOf(i, j);
      if (!color) continue;
      const [px, py] = transform.toPx(grid.x[i] - dx / 2, grid.y[j] + dy / 2);
      ctx.fillStyle = color;
      ctx.fillRect(px, py, w, h);
    }
  }
}

export function drawArm(ctx, joints, transform, color = "#1d232b") {
  ctx.strokeStyle = color;
  ctx.lineWidth = 4;
  ctx.lineCap = "round";
  ctx.beginPath();
  joints.forEach(([x, y], k) => {
    const [px, py] = transform.toPx(x, y);
    if (k === 0) ctx.moveTo(px, py);
    else ctx.lineTo(px, py);
  });
  ctx.stroke();
  ctx.fillStyle = color;
  for (const [x, y] of joints) {
    const [px, py] = transform.toPx(x, y);
    ctx.beginPath();
    ctx.arc(px, py, 3.5, 0, 2 * Math.PI);
    ctx.fill();
  }
}

export function drawPath(ctx, points, transform, color, width = 2) {
  if (!points.length) return;
  ctx.strokeStyle = color;
  ctx.lineWidth = width;
  ctx.beginPath();
  points.forEach(([x, y], k) => {
    const [px, py] = transform.toPx(x, y);
    if (k === 0) ctx.moveTo(px, py);
    else ctx.lineTo(px, py);
  });
  ctx.stroke();
}
