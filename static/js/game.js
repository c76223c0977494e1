// The collaboration game: the objects on the table; the participant clicks one, the
// server answers with the robot's pick, and both picks are animated: the participant's
// object leaves the table at the bottom edge, the robot's arm reaches for its object and
// brings it back to its base.

import { reachPath } from "./reach.js";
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

const SIZE = 26;
const PICK_MS = 700;
const REACH_MS = 900;

function ease(s) {
  return s < 0.5 ? 2 * s * s : 1 - (-2 * s + 2) ** 2 / 2;
}

// One object on the table, as the participant sees it (also the researcher's replay).
export function drawGameObject(ctx, obj, [px, py], alpha = 1) {
  ctx.save();
  ctx.globalAlpha = alpha;
  ctx.fillStyle = obj.color || "#888888";
  ctx.strokeStyle = "#1d2430";
  ctx.lineWidth = 2;
  ctx.beginPath();
  ctx.roundRect(px - SIZE / 2, py - SIZE / 2, SIZE, SIZE, 5);
  ctx.fill();
  ctx.stroke();
  ctx.restore();
}

export class GameBoard {
  constructor(canvas, geometry, demos, game, onPick) {
    this.canvas = canvas;
    this.geometry = geometry;
    this.demos = demos;
    this.objects = game.objects;
    this.remaining = new Set(game.remaining);
    this.onPick = onPick;
    this.active = !game.done;
    this.moving = null;
    this.rest = demos[0].frames[0];
    this.pose = this.rest;
    this.focused = null;
    this.unlisten = listen(canvas, this);
    this.resize();
  }

  // Arrow keys move among the objects left on the table, Space or Enter takes one.
  key(event) {
    if (!this.enabled) return;
    if (event.key === " " || event.key === "Enter") {
      if (this.focused === null || !this.remaining.has(this.focused)) return;
      event.preventDefault();
      this.onPick(this.focused);
      return;
    }
    const targets = this.objects
      .filter((obj) => this.remaining.has(obj.id))
      .map((obj) => {
        const [px, py] = this.view.toPx([obj.x, obj.y]);
        return { key: obj.id, px, py };
      });
    const current = this.remaining.has(this.focused) ? this.focused : null;
    const next = nextTarget(targets, current, event.key);
    if (next !== this.focused) {
      event.preventDefault();
      this.focused = next;
      this.draw();
    }
  }

  get enabled() {
    return this.active;
  }

  // Clicks are taken only between rounds; the clickable objects are republished.
  set enabled(value) {
    this.active = value;
    this.draw();
  }

  destroy() {
    this.unlisten();
  }

  resize() {
    const { ctx, width, height } = setupCanvas(this.canvas);
    this.ctx = ctx;
    this.view = makeView(this.geometry, this.demos, width, height);
    this.draw();
  }

  hit(event) {
    const [mx, my] = pointerPosition(this.canvas, event);
    for (const obj of this.objects) {
      if (!this.remaining.has(obj.id)) continue;
      const [px, py] = this.view.toPx([obj.x, obj.y]);
      if (Math.abs(px - mx) <= SIZE / 2 + 4 && Math.abs(py - my) <= SIZE / 2 + 4) return obj.id;
    }
    return null;
  }

  click(event) {
    if (!this.enabled) return;
    const id = this.hit(event);
    if (id !== null) this.onPick(id);
  }

  move(event) {
    this.canvas.classList.toggle("pointing", this.enabled && this.hit(event) !== null);
  }

  drawObject(obj, at, alpha = 1) {
    drawGameObject(this.ctx, obj, at, alpha);
  }

  draw() {
    const { ctx, view } = this;
    drawTable(ctx, view, this.geometry);
    const targets = [];
    for (const obj of this.objects) {
      if (!this.remaining.has(obj.id)) continue;
      const at = view.toPx([obj.x, obj.y]);
      this.drawObject(obj, at);
      if (obj.id === this.focused && this.active && document.activeElement === this.canvas) {
        drawFocus(ctx, at[0], at[1], SIZE * 0.85);
      }
      targets.push({ id: obj.id, px: at[0], py: at[1] });
    }
    drawRobot(ctx, view, this.pose);
    if (this.moving) this.drawObject(this.moving.obj, this.moving.at(), this.moving.alpha);
    publishTargets(this.canvas, this.enabled ? targets : []);
  }

  // Runs frame(e) on every animation frame for ms milliseconds, e eased from 0 to 1.
  animate(ms, frame) {
    return new Promise((resolve) => {
      let start = null;
      const step = (timestamp) => {
        if (start === null) start = timestamp;
        const s = Math.min((timestamp - start) / ms, 1);
        frame(ease(s));
        this.draw();
        if (s < 1) requestAnimationFrame(step);
        else resolve();
      };
      requestAnimationFrame(step);
    });
  }

  // Takes an object off the table: the participant's leaves at the bottom edge; the robot
  // reaches for its object with its hand and carries it back to its rest pose.
  async animatePick(id, who) {
    const obj = this.objects.find((o) => o.id === id);
    this.remaining.delete(id);
    if (!obj) return;
    const place = [obj.x, obj.y];
    if (who === "human") {
      let e = 0;
      this.moving = {
        obj,
        at: () => {
          const [x, y] = this.view.toPx(place);
          return [x, y + (this.view.height + SIZE - y) * e];
        },
        alpha: 1,
      };
      await this.animate(PICK_MS, (eased) => {
        e = eased;
        this.moving.alpha = 1 - 0.7 * e;
      });
    } else {
      const path = reachPath(this.geometry, this.demos, this.rest, place);
      const hand = () => this.view.toPx(this.pose[this.pose.length - 1]);
      this.moving = { obj, at: () => this.view.toPx(place), alpha: 1 };
      await this.animate(REACH_MS, (e) => {
        this.pose = path(e);
      });
      this.moving.at = hand;
      await this.animate(REACH_MS, (e) => {
        this.pose = path(1 - e);
        this.moving.alpha = 1 - 0.8 * e;
      });
      this.pose = this.rest;
    }
    this.moving = null;
    this.draw();
  }
}
