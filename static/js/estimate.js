// The reachability estimate: the query points on the table, toggled by clicks.

import {
  drawFocus,
  drawRobot,
  drawTable,
  listen,
  makeView,
  nextTarget,
  pointerPosition,
  publishTargets,
  setupCanvas,
} from "./scene.js";

const RADIUS = 10;

export class EstimateBoard {
  constructor(canvas, geometry, demos, points, onChange) {
    this.canvas = canvas;
    this.geometry = geometry;
    this.demos = demos;
    this.points = points;
    this.onChange = onChange;
    this.selected = new Set();
    this.hover = null;
    this.focused = null;
    this.unlisten = listen(canvas, this);
    this.resize();
  }

  destroy() {
    this.unlisten();
  }

  // Arrow keys move among the points, Space or Enter toggles one.
  key(event) {
    if (event.key === " " || event.key === "Enter") {
      if (this.focused === null) return;
      event.preventDefault();
      this.toggle(this.focused);
      return;
    }
    const targets = this.points.map((point) => {
      const [px, py] = this.view.toPx([point.x, point.y]);
      return { key: point.index, px, py };
    });
    const next = nextTarget(targets, this.focused, event.key);
    if (next !== this.focused) {
      event.preventDefault();
      this.focused = next;
      this.draw();
    }
  }

  // Marks restored (kept from before a reload): only points of this board, no onChange.
  restore(indices) {
    const known = new Set(this.points.map((point) => point.index));
    this.selected = new Set(indices.filter((index) => known.has(index)));
    this.draw();
  }

  toggle(index) {
    if (this.selected.has(index)) this.selected.delete(index);
    else this.selected.add(index);
    this.draw();
    this.onChange(this.selection());
  }

  resize() {
    const { ctx, width, height } = setupCanvas(this.canvas);
    this.ctx = ctx;
    this.view = makeView(this.geometry, this.demos, width, height);
    this.draw();
  }

  hit(event) {
    const [mx, my] = pointerPosition(this.canvas, event);
    let best = null;
    let bestDistance = RADIUS + 6;
    for (const point of this.points) {
      const [px, py] = this.view.toPx([point.x, point.y]);
      const distance = Math.hypot(px - mx, py - my);
      if (distance <= bestDistance) {
        best = point.index;
        bestDistance = distance;
      }
    }
    return best;
  }

  click(event) {
    const index = this.hit(event);
    if (index === null) return;
    this.toggle(index);
  }

  move(event) {
    const index = this.hit(event);
    this.canvas.classList.toggle("pointing", index !== null);
    if (index !== this.hover) {
      this.hover = index;
      this.draw();
    }
  }

  selection() {
    return [...this.selected].sort((a, b) => a - b);
  }

  draw() {
    const { ctx, view } = this;
    drawTable(ctx, view, this.geometry);
    drawRobot(ctx, view, this.demos[0].frames[0], { faded: true });
    const targets = [];
    for (const point of this.points) {
      const [px, py] = view.toPx([point.x, point.y]);
      const on = this.selected.has(point.index);
      ctx.beginPath();
      ctx.arc(px, py, point.index === this.hover ? RADIUS + 2 : RADIUS, 0, 2 * Math.PI);
      ctx.fillStyle = on ? "#2f6fdb" : "#ffffff";
      ctx.fill();
      ctx.lineWidth = 2;
      ctx.strokeStyle = on ? "#1c4fa8" : "#5b6575";
      ctx.stroke();
      if (on) {
        ctx.strokeStyle = "#ffffff";
        ctx.lineWidth = 2.5;
        ctx.beginPath();
        ctx.moveTo(px - 4, py);
        ctx.lineTo(px - 1, py + 3.5);
        ctx.lineTo(px + 4.5, py - 3.5);
        ctx.stroke();
      }
      if (point.index === this.focused && document.activeElement === this.canvas) {
        drawFocus(ctx, px, py, RADIUS + 6);
      }
      targets.push({ index: point.index, px, py, selected: on });
    }
    publishTargets(this.canvas, targets);
  }
}
