"""The traversal baseline.

From the neutral configuration the end effector moves, one demonstration at
a time, to a waypoint sampled uniformly among the reachable grid nodes (away
from f's boundary) that no earlier demonstration has reached (farther than
``reached_radius`` from every earlier path; any reachable node once none is
left). Each motion is REMP with the static cost (the functional motion to the
waypoint), starting where the previous demonstration ended. It is random:
figures are means over ``n_seeds`` draws.
"""

from __future__ import annotations

import numpy as np

from planner import PlannerError
from planner import belief as bm
from planner.config import TraversalParams
from planner.metrics import iou
from planner.taskplan import Demo, Planner

MAX_TRIES = 10


def _candidates(planner: Planner, margin: float) -> np.ndarray:
    inside = planner.gt.inside_distance()
    return np.flatnonzero(inside.ravel() >= margin * planner.robot.workspace_scale)


def traversal_demos(
    planner: Planner, n_demos: int, seed: int, params: TraversalParams, margin: float
) -> list[Demo]:
    """One seeded traversal draw of ``n_demos`` demonstrations."""
    rng = np.random.default_rng(seed)
    pts = planner.gt.points
    q_ik = planner.gt.q_ik.reshape(len(pts), -1)
    pool = _candidates(planner, margin)
    scale = planner.robot.workspace_scale
    demos: list[Demo] = []
    q = planner.robot.neutral_q.copy()
    for t in range(n_demos):
        fresh = pool
        if demos:
            d = np.min([bm.squared_distance_to_path(pts[pool], dm.path) for dm in demos], axis=0)
            fresh = pool[d > (params.reached_radius * scale) ** 2]
            if len(fresh) == 0:
                fresh = pool
        for _ in range(MAX_TRIES):
            k = int(fresh[rng.integers(len(fresh))])
            res = planner.solve_static(q, pts[k], q_ik[k], check=False)
            if res.success:
                break
            planner.failures.append(f"traversal seed {seed} demo {t + 1}: {res.status}")
        else:
            raise PlannerError(
                f"traversal (robot {planner.robot.name}, seed {seed}): no waypoint reached "
                f"for demo {t + 1} in {MAX_TRIES} tries; last: {res.status}"
            )
        demos.append(Demo(None, q.copy(), pts[k].copy(), res))
        q = res.q[-1].copy()
    return demos


def iou_curve(planner: Planner, demos: list[Demo]) -> list[float]:
    """Simulated IoU over the grid after each demo."""
    out = []
    b = bm.prior(planner.model, len(planner.gt.points))
    for demo in demos:
        b = bm.update(planner.model, b, planner.gt.points, demo.path, planner.robot.workspace_scale)
        out.append(iou(bm.estimate(b), planner.gt.reachable.ravel()))
    return out
