"""The PR2 as a body: its arm's links against the rest of the robot and the table.

Everything here comes from the robot file's ``collision`` section (data, not code):

- ``arm_links``: the moving arm's links as capsules (a segment between two chain
  elements and a radius). Each is covered by ``samples`` spheres centred along it
  (from ``start``, a fraction of the link, to its end); a sphere's radius is the
  link's plus half the spacing between samples, so clearing a sphere clears its
  part of the capsule.
- ``body``: fixed obstacles in the base frame, axis-aligned boxes (``min``, ``max``).
- ``tucked_left_arm``: the other arm, held at a fixed pose (``q``) on its own chain;
  its ``shapes`` (spheres at a chain element, capsules between two) are placed by
  forward kinematics at load time.
- ``table``: a half-space at ``top_z``, checked at the links' end points (a
  half-space's minimum over a segment is at an end); optional.
- ``clearance``: the gap (m) every check demands beyond touching.

A robot imported from its URDF (``python -m planner robot import``, docs/planner.md)
uses the same sections in a generic form: an ``arm_links`` capsule may end at the
robot file's ``points`` (fixed in a chain element's frame, so a capsule lies along its
link's mesh rather than between two joints; ``from == to`` is a sphere), ``body`` holds
capsules (``a``, ``b``, ``radius``) and spheres (``center``, ``radius``) besides boxes,
and ``ignore`` lists ``[arm link, body shape]`` pairs never checked (links that touch
by construction: a link and its parent, or shapes that overlap at the zero
configuration).

A configuration is collision-free when every sample sphere clears every shape, and
every link end point clears the table, by ``clearance``. Between waypoints
:func:`path_violation` checks densely the curve the animation plays
(:func:`planner.curve.joint_curve`, PCHIP in joint space, not the joint-space line):
configurations along it close enough (by the Lipschitz bound of every checked point's
motion, ``|dp| <= sum_j rho_j |dq_j|``) that no point moves more than half the
clearance to the nearer of two checked configurations, so a path that passes keeps at
least half the clearance everywhere along the motion shown.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import numpy as np

from planner.curve import joint_curve
from planner.robot import MOVING_TYPES, Robot, _parse_chain, chain_frames

NP = SimpleNamespace(fmax=np.maximum, fmin=np.minimum)


@dataclass(frozen=True)
class Shape:
    """An obstacle: a box (``a`` = min corner, ``b`` = max corner) or a capsule
    (segment ``a``-``b``, ``radius``; a sphere has ``a == b``), in the base frame."""

    name: str
    kind: str  # "box" | "capsule"
    a: np.ndarray
    b: np.ndarray
    radius: float = 0.0

    @property
    def z_range(self) -> tuple[float, float]:
        lo, hi = min(self.a[2], self.b[2]), max(self.a[2], self.b[2])
        return lo - self.radius, hi + self.radius


@dataclass(frozen=True)
class Point:
    """A checked point on the arm: ``fraction`` of the way from chain element ``i0`` to
    ``i1``, with the radius it must keep clear and its Lipschitz bound per joint."""

    label: str
    i0: int
    i1: int
    fraction: float
    radius: float
    rho: np.ndarray  # (n_q,): |dp| <= sum_j rho[j] |dq_j|

    def position(self, pts: list[Any]) -> list[Any]:
        a, b = pts[self.i0], pts[self.i1]
        f = self.fraction
        return [a[k] + f * (b[k] - a[k]) if f else a[k] for k in range(3)]


@dataclass(frozen=True)
class CollisionModel:
    clearance: float
    table_top: float
    table_points: list[Point]  # link end points against the table (radius = link's)
    samples: list[Point]  # sample spheres against the body shapes
    shapes: list[Shape]
    pairs: np.ndarray  # (P, 2) (sample, shape) index pairs the NLP enforces
    all_pairs: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 2), int))

    @property
    def points(self) -> list[Point]:
        return self.table_points + self.samples


# -- geometry ---------------------------------------------------------------------------
def squared_clearance(xp: Any, p: list[Any], shape: Shape) -> Any:
    """Squared distance from point ``p`` to the box, or to the capsule's segment."""
    acc: Any = 0.0
    if shape.kind == "box":
        for k in range(3):
            e = xp.fmax(xp.fmax(float(shape.a[k]) - p[k], p[k] - float(shape.b[k])), 0.0)
            acc = acc + e * e
        return acc
    d = shape.b - shape.a
    dd = float(d @ d)
    if dd == 0.0:
        t: Any = 0.0
    else:
        dot: Any = 0.0
        for k in range(3):
            dot = dot + (p[k] - float(shape.a[k])) * float(d[k])
        t = xp.fmin(xp.fmax(dot / dd, 0.0), 1.0)
    for k in range(3):
        e = p[k] - float(shape.a[k]) - t * float(d[k])
        acc = acc + e * e
    return acc


def _chain_lengths(robot_chain) -> np.ndarray:
    """|origin offset| of every chain element (a prismatic joint's slide included)."""
    out = []
    for el in robot_chain:
        o = np.asarray(el.origin, float)
        if el.type == "prismatic":
            o = o + np.asarray(el.axis, float) * el.fixed_value
        out.append(float(np.linalg.norm(o)))
    return np.array(out)


def _rho(robot: Robot, i0: int, i1: int, fraction: float) -> np.ndarray:
    """Per joint: the largest speed of the point per unit joint speed (distance to the axis
    bounded by the chain length from the joint to the point; for a point attached to a
    chain element's frame, the length to that element plus the point's offset)."""
    lengths = _chain_lengths(robot.chain)
    moving = [k for k, el in enumerate(robot.chain) if el.type in MOVING_TYPES]
    n = len(robot.chain)

    def reach(e: int, k: int) -> float:
        if k >= n:
            point = robot.attached[k - n]
            if point.index < e:
                return 0.0
            extra = float(np.linalg.norm(point.offset))
            return float(lengths[e + 1 : point.index + 1].sum()) + extra
        return float(lengths[e + 1 : k + 1].sum()) if k > e else 0.0

    return np.array([(1 - fraction) * reach(e, i0) + fraction * reach(e, i1) for e in moving])


def _tucked_shapes(spec: dict[str, Any]) -> list[Shape]:
    chain = _parse_chain(spec["chain"])
    pts, _ = chain_frames(NUMPY_FK, chain, [float(v) for v in spec["q"]])
    where = {el.name: np.array(p, dtype=float) for el, p in zip(chain, pts, strict=True)}
    out = []
    for s in spec["shapes"]:
        if s["type"] == "sphere":
            a = b = where[s["at"]]
        elif s["type"] == "capsule":
            a, b = where[s["from"]], where[s["to"]]
        else:
            raise ValueError(f"tucked arm shape {s['name']!r}: unknown type {s['type']!r}")
        out.append(Shape(s["name"], "capsule", a.copy(), b.copy(), float(s["radius"])))
    return out


NUMPY_FK = SimpleNamespace(cos=np.cos, sin=np.sin)


def body_shapes(robot: Robot) -> list[Shape]:
    """Every fixed obstacle of the robot's body (boxes, capsules and spheres, then the
    tucked arm's shapes)."""
    col = robot.data.get("collision") or {}
    out = []
    for s in col.get("body", []):
        if s["type"] == "box":
            a, b, radius, kind = s["min"], s["max"], 0.0, "box"
        elif s["type"] == "capsule":
            a, b, radius, kind = s["a"], s["b"], s["radius"], "capsule"
        elif s["type"] == "sphere":
            a, b, radius, kind = s["center"], s["center"], s["radius"], "capsule"
        else:
            raise ValueError(f"body shape {s['name']!r}: unknown type {s['type']!r}")
        out.append(Shape(s["name"], kind, np.array(a, float), np.array(b, float), float(radius)))
    if "tucked_left_arm" in col:
        out.extend(_tucked_shapes(col["tucked_left_arm"]))
    return out


_MODELS: dict[tuple[str, str], CollisionModel | None] = {}


def collision_model(robot: Robot) -> CollisionModel | None:
    """The robot's collision model (None without a ``collision`` section), built once."""
    key = (robot.name, robot.sha256)
    if key not in _MODELS:
        _MODELS[key] = _build(robot) if "collision" in robot.data else None
    return _MODELS[key]


def _link_length(robot: Robot, i0: int, i1: int) -> float:
    """A capsule's length: along the chain between two chain elements, or the distance
    between its ends when one is an attached point (both fixed in one frame)."""
    n = len(robot.chain)
    if i0 < n and i1 < n:
        return float(np.linalg.norm(_chain_lengths(robot.chain)[i0 + 1 : i1 + 1].sum()))
    pts = robot.points_np(np.zeros(robot.n_q))
    return float(np.linalg.norm(pts[i1] - pts[i0]))


def _build(robot: Robot) -> CollisionModel:
    col = robot.data["collision"]
    names = robot.point_names
    table_points: list[Point] = []
    samples: list[Point] = []
    owner: list[str] = []  # the arm link of each sample
    table = col.get("table")
    for link in col["arm_links"]:
        i0, i1 = names.index(link["from"]), names.index(link["to"])
        r = float(link["radius"])
        start, n = float(link.get("start", 0.0)), int(link["samples"])
        length = _link_length(robot, i0, i1)
        spacing = length * (1.0 - start) / n
        for k in range(n):
            f = start + (1.0 - start) * (k + 0.5) / n
            samples.append(
                Point(f"{link['name']}@{f:.3f}", i0, i1, f, r + spacing / 2, _rho(robot, i0, i1, f))
            )
            owner.append(link["name"])
        if table is None:
            continue
        # the table: a half-space, so the link's end points (its start is the previous
        # link's end, or the fixed shoulder) bound the whole link
        table_points.append(Point(f"{link['name']}@end", i1, i1, 0.0, r, _rho(robot, i1, i1, 0.0)))
    shapes = body_shapes(robot)
    clearance = float(col["clearance"])
    ignore = {(a, b) for a, b in col.get("ignore", [])}
    all_pairs = np.array(
        [
            (i, j)
            for i in range(len(samples))
            for j in range(len(shapes))
            if (owner[i], shapes[j].name) not in ignore
        ],
        int,
    ).reshape(-1, 2)
    top = -np.inf if table is None else float(table["top_z"])
    pairs = _prune(robot, samples, shapes, clearance, top, all_pairs)
    return CollisionModel(
        clearance=clearance,
        table_top=top,
        table_points=table_points,
        samples=samples,
        shapes=shapes,
        pairs=pairs,
        all_pairs=all_pairs,
    )


PRUNE_DISTANCE = 0.15  # m: a pair farther apart than this in every probe configuration


def _prune(
    robot: Robot,
    samples: list[Point],
    shapes: list[Shape],
    clearance: float,
    top: float,
    candidates: np.ndarray,
) -> np.ndarray:
    """The (sample, shape) pairs the NLP carries: those that come within
    :data:`PRUNE_DISTANCE` of touching in some of a fixed set of probe configurations
    (seeded, within the limits, tool within 5 cm of its plane, arm above the table).

    A heuristic that only saves constraints: every solution is re-checked against all
    pairs (:func:`path_violation`), so a pair left out can make a solve fail, never pass.
    """
    rng = np.random.default_rng(0)
    lo, hi = robot.limit_arrays()
    lo = np.where(np.isfinite(lo), lo, -np.pi)
    hi = np.where(np.isfinite(hi), hi, np.pi)
    q = lo + rng.uniform(size=(200_000, robot.n_q)) * (hi - lo)
    pts = robot.points_np(q)
    plane = robot.tool_plane_z
    keep = np.ones(len(q), dtype=bool)
    if plane is not None:
        keep &= np.abs(pts[:, robot.tool_index, 2] - plane) < 0.05
    names = robot.point_names
    for link in robot.data["collision"]["arm_links"]:
        keep &= pts[:, names.index(link["to"]), 2] >= top + float(link["radius"])
    pts = pts[keep]
    out = []
    wanted: dict[int, list[int]] = {}
    for i, j in candidates:
        wanted.setdefault(int(i), []).append(int(j))
    for i, s in enumerate(samples):
        if i not in wanted:
            continue
        p = [pts[:, s.i0, k] + s.fraction * (pts[:, s.i1, k] - pts[:, s.i0, k]) for k in range(3)]
        for j in wanted[i]:
            shape = shapes[j]
            gap = np.sqrt(squared_clearance(NP, p, shape)) - shape.radius - s.radius - clearance
            if len(gap) == 0 or gap.min() < PRUNE_DISTANCE:
                out.append((i, j))
    return np.array(out, dtype=int).reshape(-1, 2)


# -- rows for the NLP (generic over NumPy and CasADi) ---------------------------------------
def collision_rows(
    xp: Any,
    model: CollisionModel,
    pts: list[Any],
    pairs: np.ndarray,
    extra: list[Any] | None = None,
) -> list[tuple[Any, str]]:
    """Expressions ``>= 0`` for one configuration's chain positions ``pts``: the table
    (z above the top by radius + clearance) and every (sample, shape) pair
    (squared distance minus the squared radius + clearance). ``extra`` (one per
    point of :attr:`CollisionModel.points`) adds to the clearance."""
    rows: list[tuple[Any, str]] = []
    n_table = len(model.table_points)
    for k, tp in enumerate(model.table_points):
        margin = model.clearance + (0.0 if extra is None else extra[k])
        z = tp.position(pts)[2]
        rows.append((z - (model.table_top + tp.radius + margin), f"table:{tp.label}"))
    positions = [s.position(pts) for s in model.samples]
    for i, j in pairs:
        s, shape = model.samples[i], model.shapes[j]
        need: Any = shape.radius + s.radius + model.clearance
        if extra is not None:
            need = need + extra[n_table + i]
        rows.append(
            (squared_clearance(xp, positions[i], shape) - need * need, f"{shape.name}:{s.label}")
        )
    return rows


# -- every (sample, shape) pair at once (NumPy) ---------------------------------------------
@dataclass(frozen=True)
class _PairArrays:
    """:attr:`CollisionModel.all_pairs` as arrays, boxes and capsules apart (their rows of
    ``all_pairs`` in ``box_rows`` and ``capsule_rows``), each column (P, 1) to broadcast
    over configurations."""

    box_rows: np.ndarray
    box_sample: np.ndarray
    box_a: list[np.ndarray]  # per coordinate k
    box_b: list[np.ndarray]
    capsule_rows: np.ndarray
    capsule_sample: np.ndarray
    capsule_a: list[np.ndarray]
    capsule_d: list[np.ndarray]
    capsule_dd: np.ndarray  # |b - a|^2, 0 for a sphere
    shape_radius: np.ndarray  # (P, 1), all pairs in order
    sample_radius: np.ndarray
    need: np.ndarray  # radius + radius + clearance, as collision_rows adds them


_PAIR_ARRAYS: dict[int, tuple[CollisionModel, _PairArrays]] = {}


def _pair_arrays(model: CollisionModel) -> _PairArrays:
    found = _PAIR_ARRAYS.get(id(model))
    if found is not None and found[0] is model:
        return found[1]
    pairs = model.all_pairs
    shapes = [model.shapes[j] for _, j in pairs]
    samples = [model.samples[i] for i, _ in pairs]
    box = np.array([k for k, sh in enumerate(shapes) if sh.kind == "box"], dtype=int)
    cap = np.array([k for k, sh in enumerate(shapes) if sh.kind != "box"], dtype=int)

    def column(values: list[float]) -> np.ndarray:
        return np.array(values, dtype=float).reshape(-1, 1)

    ds = [shapes[k].b - shapes[k].a for k in cap]
    arrays = _PairArrays(
        box_rows=box,
        box_sample=pairs[box, 0] if box.size else np.zeros(0, int),
        box_a=[column([float(shapes[k].a[c]) for k in box]) for c in range(3)],
        box_b=[column([float(shapes[k].b[c]) for k in box]) for c in range(3)],
        capsule_rows=cap,
        capsule_sample=pairs[cap, 0] if cap.size else np.zeros(0, int),
        capsule_a=[column([float(shapes[k].a[c]) for k in cap]) for c in range(3)],
        capsule_d=[column([float(d[c]) for d in ds]) for c in range(3)],
        capsule_dd=column([float(d @ d) for d in ds]),
        shape_radius=column([sh.radius for sh in shapes]),
        sample_radius=column([sm.radius for sm in samples]),
        need=column(
            [
                sh.radius + sm.radius + model.clearance
                for sh, sm in zip(shapes, samples, strict=True)
            ]
        ),
    )
    _PAIR_ARRAYS[id(model)] = (model, arrays)
    return arrays


def pair_squared_clearances(model: CollisionModel, positions: np.ndarray) -> np.ndarray:
    """:func:`squared_clearance` of every pair of ``model.all_pairs``, shape (P, M), for
    the samples' positions (n_samples, 3, M): the same floating-point operations in the
    same order as the one-pair function, for all pairs at once."""
    arr = _pair_arrays(model)
    out = np.empty((len(model.all_pairs), positions.shape[2]))
    if arr.box_rows.size:
        p = positions[arr.box_sample]  # (Pb, 3, M)
        acc: Any = 0.0
        for k in range(3):
            e = np.maximum(np.maximum(arr.box_a[k] - p[:, k], p[:, k] - arr.box_b[k]), 0.0)
            acc = acc + e * e
        out[arr.box_rows] = acc
    if arr.capsule_rows.size:
        p = positions[arr.capsule_sample]
        dot: Any = 0.0
        for k in range(3):
            dot = dot + (p[:, k] - arr.capsule_a[k]) * arr.capsule_d[k]
        dd = arr.capsule_dd
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(dd == 0.0, 0.0, np.minimum(np.maximum(dot / dd, 0.0), 1.0))
        acc = 0.0
        for k in range(3):
            e = p[:, k] - arr.capsule_a[k] - t * arr.capsule_d[k]
            acc = acc + e * e
        out[arr.capsule_rows] = acc
    return out


def sample_positions(model: CollisionModel, per: list[Any]) -> np.ndarray:
    """The samples' positions (n_samples, 3, M) from chain positions ``per`` (one list of
    three (M,) coordinates per chain element)."""
    return np.stack([np.stack(np.broadcast_arrays(*s.position(per))) for s in model.samples])


def pair_violations(model: CollisionModel, per: list[Any]) -> np.ndarray:
    """The largest violation of the (sample, shape) rows of :func:`collision_rows` over all
    pairs, per configuration (M,), from chain positions ``per``: max(0, need^2 - d^2)."""
    if not len(model.all_pairs):
        return np.zeros(len(per[0][0]))
    sq = pair_squared_clearances(model, sample_positions(model, per))
    need = _pair_arrays(model).need
    return np.asarray(np.maximum(0.0 - (sq - need * need), 0.0).max(axis=0))


# -- the dense check (NumPy) ------------------------------------------------------------------
def _gaps(model: CollisionModel, pts: np.ndarray) -> np.ndarray:
    """Clearance left (m) beyond the demanded one, per configuration, shape (M,) for chain
    positions (M, n_elements, 3): the minimum over every check (all pairs)."""
    cols = [pts[:, :, k] for k in range(3)]
    per = [[c[:, e] for c in cols] for e in range(pts.shape[1])]
    worst = np.full(len(pts), np.inf)
    for tp in model.table_points:
        z = tp.position(per)[2]
        worst = np.minimum(worst, z - (model.table_top + tp.radius))
    if len(model.all_pairs):
        arr = _pair_arrays(model)
        d = np.sqrt(pair_squared_clearances(model, sample_positions(model, per)))
        worst = np.minimum(worst, (d - arr.shape_radius - arr.sample_radius).min(axis=0))
    return worst


def configuration_gap(robot: Robot, q: np.ndarray) -> np.ndarray:
    """Gap (m) between the arm and the nearest of the table and the body, per
    configuration (M, n_q); the demanded clearance is not subtracted."""
    model = collision_model(robot)
    q = np.atleast_2d(np.asarray(q, dtype=float))
    if model is None:
        return np.full(len(q), np.inf)
    return _gaps(model, robot.points_np(q))


def substeps(model: CollisionModel, dq: np.ndarray) -> np.ndarray:
    """Sub-steps per segment (joint steps dq of shape (S, n_q)): the segment's largest
    displacement bound over the clearance, rounded up (at least 1)."""
    rho = np.stack([p.rho for p in model.points])  # (P, n_q)
    reach = (np.abs(dq) @ rho.T).max(axis=1)  # (S,) the largest displacement bound
    return np.maximum(1, np.ceil(reach / model.clearance)).astype(int)


FINE = 8  # curve samples per sub-step from which the dense check picks its configurations


def checked_configurations(model: CollisionModel, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The configurations the dense check tests on the curve the animation plays through
    waypoints q (N >= 2, n_q) (:func:`planner.curve.joint_curve`), and the gap (m) each
    must keep.

    The curve is sampled :data:`FINE` times per sub-step (:func:`substeps` of each
    segment's joint change); a fine step's displacement bound is the largest over the
    checked points of sum_j rho_j |dq_j|, which bounds its motion because every joint is
    monotone between two waypoints. The checked configurations are the waypoints and,
    between them, the farthest fine samples at most one clearance of summed bound
    apart. A checked configuration must keep half the clearance plus half the larger
    bound to its neighbours: any configuration of the curve between two checked ones
    is within half their bound of one of them, so a path that passes keeps at least
    half the clearance everywhere along the curve.
    """
    curve = joint_curve(q)
    c = model.clearance
    wp, knots = curve.waypoints, curve.knots
    if len(wp) < 2:
        return wp, np.full(1, c / 2)
    n = substeps(model, np.diff(wp, axis=0)) * FINE
    s = np.concatenate(
        [knots[i] + (knots[i + 1] - knots[i]) * np.arange(k) / k for i, k in enumerate(n)]
        + [knots[-1:]]
    )
    at_knot = np.concatenate([[0], np.cumsum(n)])  # fine index of every waypoint
    qf = curve(s)
    qf[at_knot] = wp  # the waypoints themselves, not their interpolated rounding
    rho = np.stack([p.rho for p in model.points])  # (P, n_q)
    bound = (np.abs(np.diff(qf, axis=0)) @ rho.T).max(axis=1)
    cum = np.concatenate([[0.0], np.cumsum(bound)])
    picked = [0]
    knot = 1
    while picked[-1] < len(s) - 1:
        last = picked[-1]
        if at_knot[knot] <= last:
            knot += 1
        j = int(np.searchsorted(cum, cum[last] + c, side="right")) - 1
        picked.append(min(max(j, last + 1), int(at_knot[knot])))
    idx = np.array(picked)
    apart = np.diff(cum[idx])
    neighbour = np.maximum(np.concatenate([[0.0], apart]), np.concatenate([apart, [0.0]]))
    return qf[idx], c / 2 + neighbour / 2


def path_violation(robot: Robot, q: np.ndarray) -> float:
    """Largest collision violation (m) along the curve through waypoints q (N, n_q) that
    the animation plays (:func:`checked_configurations`).

    0 means the whole curve keeps at least half the clearance from the body and the
    table (a robot without a collision model has none; a single configuration must
    only be clear).
    """
    model = collision_model(robot)
    q = np.atleast_2d(np.asarray(q, dtype=float))
    if model is None or len(q) < 2:
        return 0.0 if model is None else max(0.0, -float(configuration_gap(robot, q).min()))
    qq, demand = checked_configurations(model, q)
    gap = _gaps(model, robot.points_np(qq))
    return float(max(0.0, (demand - gap).max()))


def dense_check_count(robot: Robot, q: np.ndarray) -> int:
    """How many configurations :func:`path_violation` checks for waypoints q (N, n_q)."""
    model = collision_model(robot)
    q = np.atleast_2d(np.asarray(q, float))
    if model is None or len(q) < 2:
        return len(q)
    return len(checked_configurations(model, q)[0])


def body_footprint(robot: Robot) -> list[dict[str, Any]]:
    """The body seen from above in the workspace frame, for the participant's drawing:
    boxes as ``{"name", "type": "box", "x": [lo, hi], "y": [lo, hi]}``, capsules (the tucked
    arm) as ``{"name", "type": "capsule", "a": [x, y], "b": [x, y], "radius"}``. Only
    shapes that rise above the table top (what a participant sees over the table's edge)
    and the base (what they stand on)."""
    model = collision_model(robot)
    if model is None:
        return []
    out: list[dict[str, Any]] = []
    for shape in model.shapes:
        if shape.z_range[1] <= model.table_top and shape.name != "base":
            continue
        if shape.kind == "box":
            corners = robot.to_workspace(np.stack([shape.a, shape.b]))
            lo, hi = corners.min(axis=0), corners.max(axis=0)
            out.append(
                {
                    "name": shape.name,
                    "type": "box",
                    "x": [float(lo[0]), float(hi[0])],
                    "y": [float(lo[1]), float(hi[1])],
                }
            )
        else:
            a, b = robot.to_workspace(np.stack([shape.a, shape.b]))
            out.append(
                {
                    "name": shape.name,
                    "type": "capsule",
                    "a": [float(a[0]), float(a[1])],
                    "b": [float(b[0]), float(b[1])],
                    "radius": shape.radius,
                }
            )
    return out
