"""Seeded object layouts for the collaboration game, away from the reachability boundary.

The robot files fix 4 objects per robot (2 reachable); the reward the simulation
reports is read at those 4 positions only, and one of them may lie close to the
boundary of the reachable workspace (robot A's unreachable ``o4`` is 1.4 cm from
it), where a small change in the belief flips the simulated human's choice.
:func:`sample_layouts` draws many layouts instead: ``n_reachable`` reachable and
``n_unreachable`` unreachable objects on grid nodes of the workspace, each at
least ``min_distance`` (m) from the reachability boundary, and at least
``min_separation`` (m) from each other.

Candidates are grid nodes whose distance to the boundary on the ground-truth grid
(Euclidean distance transform: from a node to the nearest node of the other
class, less one grid spacing) is at least ``min_distance``. The grid misses
features thinner than its spacing (robot A's reachable set ends in a thin wedge
at its outer rim), so each drawn object is then checked exactly, else the draw
is rejected:

- planar arms: the reachable set is the image of the joint-limit box under the
  forward kinematics, so its boundary lies on the image of the box's four edges
  and of the singular lines (elbow at 0 or pi) inside it; of those curves
  (sampled densely) the points with an unreachable point within 0.2 mm are the
  boundary. The object's class is checked with the closed-form classifier
  (:func:`planner.reachability.classify_points`) and its distance to that
  boundary must be at least ``min_distance``;
- the PR2 (one IK solve per point): the object and a disc of points around it
  (rings at radii up to ``min_distance``) must all be of the object's class.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from planner import PlannerError
from planner.game import GameObject
from planner.reachability import GroundTruth, classify_points
from planner.robot import Robot

__all__ = [
    "COLORS",
    "DISC",
    "boundary_distance",
    "disc_points",
    "planar_boundary",
    "sample_layouts",
]

COLORS = ("red", "blue", "green", "orange", "purple", "brown")
MAX_TRIES = 1000
#: the exact check's disc: (ring radii as fractions of min_distance, points per ring)
DISC = {"pr2": ((0.5, 1.0), 12)}


def disc_points(center: np.ndarray, radius: float, kind: str) -> np.ndarray:
    """The exact check's points around ``center`` (2,): rings up to ``radius``; (n, 2)."""
    fractions, n = DISC.get(kind, DISC["pr2"])
    ang = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    rings = [
        np.stack([f * radius * np.cos(ang), f * radius * np.sin(ang)], axis=1) for f in fractions
    ]
    return np.asarray(center, dtype=float)[None] + np.concatenate(rings)


EDGE_SAMPLES = 8000  # per edge of the joint-limit box


BOUNDARY_PROBE = 2e-4  # m: a curve point with an unreachable point this near is boundary


def planar_boundary(robot: Robot) -> np.ndarray:
    """Points on a planar arm's reachability boundary (see the module docstring); (n, 2)."""
    lo, hi = robot.limit_arrays()
    if robot.n_q != 2 or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise PlannerError(f"robot {robot.name}: expected 2 bounded joints")
    t = np.linspace(0.0, 1.0, EDGE_SAMPLES)
    q1 = lo[0] + t * (hi[0] - lo[0])
    q2 = lo[1] + t * (hi[1] - lo[1])
    curves = [
        np.stack([np.full_like(t, lo[0]), q2], 1),
        np.stack([np.full_like(t, hi[0]), q2], 1),
    ]
    for elbow in (lo[1], hi[1], -np.pi, 0.0, np.pi):  # the box's edges, the singular lines
        if lo[1] <= elbow <= hi[1]:
            curves.append(np.stack([q1, np.full_like(t, elbow)], 1))
    pts = np.asarray(robot.ee_np(np.concatenate(curves)), dtype=float)
    ang = np.linspace(0.0, 2.0 * np.pi, 8, endpoint=False)
    probe = BOUNDARY_PROBE * np.stack([np.cos(ang), np.sin(ang)], 1)
    near = (pts[:, None, :] + probe[None]).reshape(-1, 2)
    reach = np.asarray(classify_points(robot, near), dtype=bool).reshape(len(pts), len(ang))
    return pts[~reach.all(axis=1)]


_BOUNDARY: dict[str, np.ndarray] = {}


def _clear_of_boundary(robot: Robot, xy: np.ndarray, reachable: bool, radius: float) -> bool:
    xy = np.asarray(xy, dtype=float)
    if robot.kind == "planar":
        if robot.sha256 not in _BOUNDARY:
            _BOUNDARY[robot.sha256] = planar_boundary(robot)
        if bool(classify_points(robot, xy[None])[0]) != reachable:
            return False
        gap = float(np.min(np.linalg.norm(_BOUNDARY[robot.sha256] - xy, axis=1)))
        return gap >= radius + BOUNDARY_PROBE
    pts = disc_points(xy, radius, robot.kind)
    ws = robot.workspace
    inside = (
        (pts[:, 0] >= ws["x"][0])
        & (pts[:, 0] <= ws["x"][1])
        & (pts[:, 1] >= ws["y"][0])
        & (pts[:, 1] <= ws["y"][1])
    )
    pts = np.concatenate([np.asarray(xy, dtype=float)[None], pts[inside]])
    return bool(np.all(np.asarray(classify_points(robot, pts), dtype=bool) == reachable))


def boundary_distance(gt: GroundTruth) -> np.ndarray:
    """A lower bound (m) on each grid node's distance to the reachability boundary; (nx*ny,).

    Zero where the grid has no node of the other class at all is not possible: a
    workspace with only one class raises :class:`PlannerError`.
    """
    from scipy.ndimage import distance_transform_edt

    reach = gt.reachable
    if reach.all() or not reach.any():
        raise PlannerError("boundary_distance: the workspace grid has a single class")
    spacing = float(max(gt.xs[1] - gt.xs[0], gt.ys[1] - gt.ys[0]))
    to_unreachable = distance_transform_edt(reach) * spacing
    to_reachable = distance_transform_edt(~reach) * spacing
    d = np.where(reach, to_unreachable, to_reachable) - spacing
    return np.maximum(d, 0.0).ravel()


def sample_layouts(
    robot: Robot,
    gt: GroundTruth,
    n_layouts: int,
    seed: int = 0,
    min_distance: float = 0.05,
    n_reachable: int = 2,
    n_unreachable: int = 2,
    min_separation: float = 0.03,
    progress: Callable[[int], None] | None = None,
) -> list[tuple[GameObject, ...]]:
    """``n_layouts`` seeded layouts; each a tuple of objects, reachable ones first.
    ``progress(k)`` is called once layout ``k`` of ``n_layouts`` is drawn (for the PR2 each
    object is classified by IK with its body, seconds a layout).

    Layout ``k`` is drawn from ``numpy.random.default_rng([seed, k])``, so it
    depends on ``seed`` and ``k`` alone. Raises :class:`PlannerError` when the
    workspace has too few nodes that far from the boundary.
    """
    pts = gt.points
    far = boundary_distance(gt) >= min_distance
    truth = gt.reachable.ravel()
    pools = {True: np.flatnonzero(far & truth), False: np.flatnonzero(far & ~truth)}
    need = {True: n_reachable, False: n_unreachable}
    for side, pool in pools.items():
        if len(pool) < need[side]:
            what = "reachable" if side else "unreachable"
            raise PlannerError(
                f"robot {robot.name}: {len(pool)} {what} grid nodes are {min_distance} m "
                f"from the boundary; need {need[side]}"
            )
    verdict: dict[int, bool] = {}  # node -> passed the exact check (memoised)

    def clear(node: int, side: bool) -> bool:
        if node not in verdict:
            verdict[node] = _clear_of_boundary(robot, pts[node], side, min_distance)
        return verdict[node]

    layouts = []
    for k in range(n_layouts):
        rng = np.random.default_rng([seed, k])
        for _ in range(MAX_TRIES):
            chosen: list[int] = []
            for side in (True, False):
                for _ in range(need[side]):
                    pool = pools[side]
                    if chosen:
                        gap = np.min(
                            np.linalg.norm(pts[pool][:, None] - pts[chosen][None], axis=2), axis=1
                        )
                        pool = pool[gap >= min_separation]
                    if len(pool) == 0:
                        break
                    node = int(pool[rng.integers(len(pool))])
                    if not clear(node, side):
                        break
                    chosen.append(node)
            if len(chosen) == n_reachable + n_unreachable:
                break
        else:
            raise PlannerError(
                f"robot {robot.name}: no layout with objects {min_separation} m apart and "
                f"{min_distance} m from the boundary in {MAX_TRIES} tries"
            )
        xy = pts[chosen]
        exact = classify_points(robot, xy)
        expected = [True] * n_reachable + [False] * n_unreachable
        if [bool(v) for v in exact] != expected:  # the grid and the classifier disagree
            raise PlannerError(f"robot {robot.name}: layout {k} misclassified by the grid")
        layouts.append(
            tuple(
                GameObject(
                    f"o{i + 1}", round(float(x), 6), round(float(y), 6), COLORS[i % len(COLORS)], r
                )
                for i, ((x, y), r) in enumerate(zip(xy, expected, strict=True))
            )
        )
        if progress is not None:
            progress(k + 1)
    return layouts
