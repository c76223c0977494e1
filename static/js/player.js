// The demonstrations as canvas animations. Time comes from the requestAnimationFrame
// timestamp, never from counting frames, so every screen plays at the same speed.

import { drawRobot, drawTable, drawTrace, makeView, setupCanvas } from "./scene.js";

function lerpPose(a, b, s) {
  return a.map(([x, y], i) => [x + (b[i][0] - x) * s, y + (b[i][1] - y) * s]);
}

// A demo's pose at time t (s), interpolated between its frames, and the hand's trail
// so far: the one definition of what a demo shows at a moment, for every player.
export function poseAt(demo, t) {
  const last = demo.frames.length - 1;
  const f = Math.min(Math.max(t * demo.fps, 0), last);
  const i = Math.min(Math.floor(f), last - 1);
  const pose = lerpPose(demo.frames[i], demo.frames[i + 1], f - i);
  const trail = demo.frames.slice(0, i + 1).map((frame) => frame[frame.length - 1]);
  trail.push(pose[pose.length - 1]);
  return { pose, trail };
}

export class DemoPlayer {
  constructor(canvas, geometry, demos) {
    this.canvas = canvas;
    this.geometry = geometry;
    this.demos = demos;
    this.current = null;
    this.resize();
  }

  resize() {
    const { ctx, width, height } = setupCanvas(this.canvas);
    this.ctx = ctx;
    this.view = makeView(this.geometry, this.demos, width, height);
    this.still();
  }

  pose(demo, t) {
    return poseAt(demo, t);
  }

  draw(demo, t) {
    drawTable(this.ctx, this.view, this.geometry);
    const { pose, trail } = this.pose(demo, t);
    drawTrace(this.ctx, this.view, trail);
    drawRobot(this.ctx, this.view, pose);
  }

  still(index = null) {
    if (index === null) {
      drawTable(this.ctx, this.view, this.geometry);
      drawRobot(this.ctx, this.view, this.demos[0].frames[0]);
    } else {
      const demo = this.demos[index];
      this.draw(demo, demo.duration_s);
    }
  }

  // Plays one demo; resolves with {index, duration_ms, complete} when it ends, or when
  // another play or stop() interrupts it (then complete is false).
  play(index) {
    this.stop();
    const demo = this.demos[index];
    return new Promise((resolve) => {
      const run = { index, start: null, frame: 0, finish: null };
      run.finish = (now, complete) => {
        cancelAnimationFrame(run.frame);
        this.current = null;
        const elapsed = run.start === null ? 0 : now - run.start;
        resolve({ index, duration_ms: Math.round(elapsed), complete });
      };
      const step = (timestamp) => {
        if (run.start === null) run.start = timestamp;
        const t = (timestamp - run.start) / 1000;
        if (t >= demo.duration_s) {
          this.draw(demo, demo.duration_s);
          run.finish(timestamp, true);
          return;
        }
        this.draw(demo, t);
        run.frame = requestAnimationFrame(step);
      };
      this.current = run;
      run.frame = requestAnimationFrame(step);
    });
  }

  stop() {
    if (this.current) this.current.finish(performance.now(), false);
  }
}
