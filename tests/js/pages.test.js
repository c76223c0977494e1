// Unit tests of the pages' logic modules (static/js), run with Node's own test runner
// (`node --test tests/js`, from `make test`): the parts that compute rather than draw.
import assert from "node:assert/strict";
import { test } from "node:test";

import { poseAt } from "../../static/js/player.js";
import { reachPath } from "../../static/js/reach.js";
import { nextTarget } from "../../static/js/scene.js";
import { browserStorage, tabStorage } from "../../static/js/storage.js";

const close = (a, b, tolerance = 1e-9) =>
  assert.ok(Math.abs(a - b) <= tolerance, `${a} is not within ${tolerance} of ${b}`);

// A demo of three frames of a two-link arm (base, elbow, hand) at 2 frames a second.
const demo = {
  fps: 2,
  frames: [
    [[0, 0], [1, 0], [2, 0]],
    [[0, 0], [0, 1], [0, 2]],
    [[0, 0], [-1, 0], [-2, 0]],
  ],
};

test("a demo's pose is its frames at their times and a blend between them", () => {
  assert.deepEqual(poseAt(demo, 0).pose, demo.frames[0]);
  assert.deepEqual(poseAt(demo, 0.5).pose, demo.frames[1]);
  const between = poseAt(demo, 0.25).pose;
  assert.deepEqual(between[2], [1, 1]); // halfway from (2, 0) to (0, 2)
  // Before the start and past the end the pose holds, and the trail ends at the hand.
  assert.deepEqual(poseAt(demo, -1).pose, demo.frames[0]);
  const end = poseAt(demo, 10);
  assert.deepEqual(end.pose, demo.frames[2]);
  assert.deepEqual(end.trail, [[2, 0], [0, 2], [-2, 0]]);
});

function planarHand(base, [l1, l2], points) {
  // The hand of the pose whose elbow is points[1]: the link lengths are kept.
  const [elbow, hand] = [points[1], points[2]];
  close(Math.hypot(elbow[0] - base[0], elbow[1] - base[1]), l1);
  close(Math.hypot(hand[0] - elbow[0], hand[1] - elbow[1]), l2);
  return hand;
}

test("a two-link arm reaches the object with its links' lengths, the elbow as at rest", () => {
  const geometry = { kind: "planar", links: [{ length: 0.3 }, { length: 0.2 }] };
  // The rest pose bends the elbow clockwise (a negative elbow angle).
  const rest = [[0, 0], [0.3, 0], [0.3 + 0.2 * Math.cos(-0.8), 0.2 * Math.sin(-0.8)]];
  const target = [0.1, 0.35];
  const path = reachPath(geometry, [], rest, target);
  assert.deepEqual(path(0).map((p) => p.map((v) => Math.round(v * 1e9) / 1e9)),
    rest.map((p) => p.map((v) => Math.round(v * 1e9) / 1e9)));
  const [hx, hy] = planarHand([0, 0], [0.3, 0.2], path(1));
  close(hx, target[0]);
  close(hy, target[1]);
  for (const s of [0.25, 0.5, 0.75]) planarHand([0, 0], [0.3, 0.2], path(s));
  // The elbow stays on the rest pose's side: the cross product of the links keeps its sign.
  const [b, e, h] = path(1);
  const cross = (e[0] - b[0]) * (h[1] - e[1]) - (e[1] - b[1]) * (h[0] - e[0]);
  assert.ok(cross < 0, `the elbow flipped (${cross})`);
});

test("an object out of reach is reached toward as far as the arm goes", () => {
  const geometry = { kind: "planar", links: [{ length: 0.3 }, { length: 0.2 }] };
  const rest = [[0, 0], [0.3, 0], [0.3 + 0.2 * Math.cos(0.5), 0.2 * Math.sin(0.5)]];
  const [, , hand] = reachPath(geometry, [], rest, [0, 2])(1);
  close(Math.hypot(hand[0], hand[1]), 0.5);
  close(Math.atan2(hand[1], hand[0]), Math.PI / 2, 1e-6);
});

test("any other arm turns a demonstrated pose about its shoulder onto the object", () => {
  const geometry = { kind: "spatial", links: [{ length: 0.4 }, { length: 0.3 }, { length: 0.1 }] };
  const rest = [[0, 0], [0.1, -0.2], [0.2, -0.3], [0.25, -0.3]];
  const demos = [{ fps: 1, frames: [rest, [[0, 0], [0.3, 0], [0.5, 0], [0.6, 0]]] }];
  const target = [0, 0.58];
  const path = reachPath(geometry, demos, rest, target);
  const start = path(0);
  rest.forEach((p, i) => {
    close(start[i][0], p[0]);
    close(start[i][1], p[1]);
  });
  const end = path(1);
  close(end.at(-1)[0], target[0]);
  close(end.at(-1)[1], target[1]);
  assert.deepEqual(end[0], [0, 0]); // the shoulder does not move
});

test("the arrow keys go to the nearest target that way, and stay where none is", () => {
  const targets = [
    { key: "a", px: 0, py: 0 },
    { key: "b", px: 50, py: -5 },
    { key: "c", px: 40, py: 60 },
    { key: "d", px: 200, py: 0 },
  ];
  assert.equal(nextTarget(targets, "a", "ArrowRight"), "b");
  assert.equal(nextTarget(targets, "b", "ArrowRight"), "d");
  assert.equal(nextTarget(targets, "a", "ArrowDown"), "c");
  assert.equal(nextTarget(targets, "a", "ArrowLeft"), "a");
  assert.equal(nextTarget(targets, "a", "Enter"), "a");
  assert.equal(nextTarget(targets, "gone", "ArrowRight"), "a"); // the first, from nowhere
  assert.equal(nextTarget([], "a", "ArrowRight"), "a");
});

test("refused web storage keeps the values for the page's lifetime", () => {
  // No window here, as in a frame whose browser refuses third-party storage.
  tabStorage.set("calib:token", "t1");
  browserStorage.set("calib:marks", "[1,2]");
  assert.equal(tabStorage.get("calib:token"), "t1");
  assert.equal(browserStorage.get("calib:marks"), "[1,2]");
  tabStorage.remove("calib:token");
  assert.equal(tabStorage.get("calib:token"), null);
});
