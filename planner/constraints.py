"""Per-configuration constraints shared by IK, ground truth and REMP.

For a planar arm there are none beyond joint limits. For the PR2 (and any robot
on a plane, :attr:`planner.robot.Robot.on_plane`: an imported arm given a tool plane)
every configuration keeps the tool frame on the horizontal tool plane with its
approach axis held, and its arm clear of the table and of its own body
(base, torso, head, the tucked left arm: :mod:`planner.body`). A robot in 3D
(``workspace.space = "3d"``) has the hand free: only the table and body rows.

- tool plane:   z_tool - z_plane = 0
- approach:     R[2, 0] = 0 (the PR2's: tool x-axis has no vertical component; in
                general ``tool_plane.approach = "horizontal"``, R[2, k] = 0 for the
                tool axis k), or ``"down"``: R[0, k] = R[1, k] = 0 and R[2, k] <= -1/2
                (tool axis k along -z: the Panda's hand reaching down onto a table)
- table:        z_p - (top_z + r_p + c) >= 0 at every link's end point p
- body:         d(s, O)^2 - (R_O + r_s + c)^2 >= 0 for every sample sphere s on the
                links and every body shape O (d: distance to the box, or to the
                capsule's segment; c: the clearance)

The same functions give the NumPy check used to verify solutions, so what the
solver enforces is what the tests check; between waypoints
:func:`planner.body.path_violation` checks the path densely.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import casadi as ca
import numpy as np

from planner.body import NP, collision_model, collision_rows, pair_violations
from planner.robot import Robot

CA = SimpleNamespace(fmax=ca.fmax, fmin=ca.fmin)


@dataclass(frozen=True)
class ConstraintSet:
    """CasADi expressions ``g(q)`` with bounds ``lbg <= g <= ubg``."""

    g: Any
    lbg: np.ndarray
    ubg: np.ndarray
    labels: list[str]

    @property
    def size(self) -> int:
        return int(self.lbg.size)


def _raw_constraints(
    robot: Robot, points: list[Any], rot: list[list[Any]], xp: Any, pairs: str = "all"
) -> list[tuple]:
    """(expression, lo, hi, label) for one configuration; generic over NumPy/CasADi.

    ``pairs``: ``"all"`` (sample, shape) pairs, ``"nlp"``: those the NLPs carry
    (:attr:`planner.body.CollisionModel.pairs`), or ``"none"`` (the table only).
    """
    if not robot.constrained:
        return []
    model = collision_model(robot)
    assert model is not None
    rows: list[tuple] = []
    if robot.on_plane:
        tool = points[robot.tool_index]
        rows.append((tool[2] - robot.tool_plane_z, 0.0, 0.0, "tool_plane"))
        rows += approach_rows(robot, rot)
    chosen = {"all": model.all_pairs, "nlp": model.pairs, "none": model.all_pairs[:0]}[pairs]
    for expr, label in collision_rows(xp, model, points, chosen):
        rows.append((expr, 0.0, np.inf, label))
    return rows


def approach_rows(robot: Robot, rot: list[list[Any]]) -> list[tuple]:
    """(expression, lo, hi, label) holding the tool axis (:attr:`Robot.approach`)."""
    mode, k = robot.approach
    if mode == "horizontal":
        return [(rot[2][k], 0.0, 0.0, "approach_horizontal")]
    return [
        (rot[0][k], 0.0, 0.0, "approach_down_x"),
        (rot[1][k], 0.0, 0.0, "approach_down_y"),
        (rot[2][k], -np.inf, -0.5, "approach_down"),
    ]


def configuration_constraints(robot: Robot, q: Any, pairs: str = "all") -> ConstraintSet:
    """Constraints of one configuration ``q`` (CasADi column of length n_q)."""
    pts, rot = robot.frames_ca(q)
    rows = _raw_constraints(robot, [ca.vertcat(*p) for p in pts], rot, CA, pairs)
    if not rows:
        return ConstraintSet(ca.SX(0, 1), np.zeros(0), np.zeros(0), [])
    return ConstraintSet(
        g=ca.vertcat(*[r[0] for r in rows]),
        lbg=np.array([r[1] for r in rows], dtype=float),
        ubg=np.array([r[2] for r in rows], dtype=float),
        labels=[r[3] for r in rows],
    )


def constraint_violation(robot: Robot, q: np.ndarray) -> np.ndarray:
    """Largest violation of the configuration constraints, shape (M,) for q (M, n_q).

    Joint limits are included; 0 means every constraint holds.
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))
    lo, hi = robot.limit_arrays()
    worst = np.maximum(np.max(lo - q, axis=1), np.max(q - hi, axis=1)).clip(min=0.0)
    if not robot.constrained:
        return worst
    pts, rot = robot.frames_np(q)
    arrays = [
        np.stack([np.broadcast_to(np.asarray(c, float), q.shape[:1]) for c in p]) for p in pts
    ]
    # The tool plane, the approach and the table row by row; the (sample, shape) pairs all
    # at once (the same values as their rows one by one).
    for expr, lo_b, hi_b, _ in _raw_constraints(robot, arrays, rot, NP, pairs="none"):
        e = np.broadcast_to(np.asarray(expr, dtype=float), q.shape[:1])
        worst = np.maximum(worst, np.maximum(lo_b - e, e - hi_b).clip(min=0.0))
    model = collision_model(robot)
    assert model is not None
    return np.maximum(worst, pair_violations(model, arrays))
