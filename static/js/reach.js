// How the robot's arm reaches an object in the game: a motion from its rest pose to a pose
// whose hand is on the object, as a function of s in [0, 1] returning the display points.
//
// A two-link planar arm gets its pose from the analytic inverse kinematics of the link
// lengths in its geometry, with the elbow bent the way the rest pose bends it, and moves
// joint by joint. Any other arm (the PR2, seen from above) takes the demonstrated pose
// whose hand is as far from the shoulder as the object, turned about the shoulder's
// vertical axis (the shoulder pan joint) until the hand points at the object; its display
// points move along arcs about the shoulder.

const wrap = (a) => Math.atan2(Math.sin(a), Math.cos(a));

function planarAngles([p0, p1, p2]) {
  const a1 = Math.atan2(p1[1] - p0[1], p1[0] - p0[0]);
  const a2 = wrap(Math.atan2(p2[1] - p1[1], p2[0] - p1[0]) - a1);
  return [a1, a2];
}

function planarPose(base, [l1, l2], [a1, a2]) {
  const elbow = [base[0] + l1 * Math.cos(a1), base[1] + l1 * Math.sin(a1)];
  const hand = [elbow[0] + l2 * Math.cos(a1 + a2), elbow[1] + l2 * Math.sin(a1 + a2)];
  return [base, elbow, hand];
}

function twoLinkPath(lengths, rest, target) {
  const [l1, l2] = lengths;
  const base = rest[0];
  const start = planarAngles(rest);
  const dx = target[0] - base[0];
  const dy = target[1] - base[1];
  const r = Math.min(Math.max(Math.hypot(dx, dy), Math.abs(l1 - l2)), l1 + l2);
  const c = Math.min(Math.max((r * r - l1 * l1 - l2 * l2) / (2 * l1 * l2), -1), 1);
  const a2 = (start[1] < 0 ? -1 : 1) * Math.acos(c);
  const a1 = Math.atan2(dy, dx) - Math.atan2(l2 * Math.sin(a2), l1 + l2 * Math.cos(a2));
  const goal = [start[0] + wrap(a1 - start[0]), a2];
  return (s) =>
    planarPose(base, lengths, [
      start[0] + (goal[0] - start[0]) * s,
      start[1] + (goal[1] - start[1]) * s,
    ]);
}

function polar(origin, [x, y]) {
  return [Math.hypot(x - origin[0], y - origin[1]), Math.atan2(y - origin[1], x - origin[0])];
}

function demonstratedPath(demos, rest, target) {
  const mount = rest[0];
  const [radius, bearing] = polar(mount, target);
  let best = rest;
  let bestError = Infinity;
  for (const demo of demos) {
    for (const frame of demo.frames) {
      const error = Math.abs(polar(mount, frame[frame.length - 1])[0] - radius);
      if (error < bestError) {
        best = frame;
        bestError = error;
      }
    }
  }
  const turn = wrap(bearing - polar(mount, best[best.length - 1])[1]);
  const from = rest.map((p) => polar(mount, p));
  const to = best.map((p) => {
    const [r, a] = polar(mount, p);
    return [r, a + turn];
  });
  const last = to.length - 1;
  return (s) =>
    from.map(([r0, a0], i) => {
      if (i === 0) return mount;
      const [r1, a1] = to[i];
      const r = r0 + (r1 - r0) * s;
      const a = a0 + wrap(a1 - a0) * s;
      const point = [mount[0] + r * Math.cos(a), mount[1] + r * Math.sin(a)];
      // The last few millimetres between the demonstrated hand and the object.
      if (i === last) {
        const [hx, hy] = [mount[0] + r1 * Math.cos(a1), mount[1] + r1 * Math.sin(a1)];
        point[0] += (target[0] - hx) * s;
        point[1] += (target[1] - hy) * s;
      }
      return point;
    });
}

export function reachPath(geometry, demos, rest, target) {
  const lengths = geometry.links.map((link) => link.length);
  if (geometry.kind === "planar" && lengths.length === 2 && rest.length === 3) {
    return twoLinkPath(lengths, rest, target);
  }
  return demonstratedPath(demos, rest, target);
}
