"""Per-configuration constraints shared by IK, ground truth and REMP.

For a planar arm there are none beyond joint limits. For the PR2 every
configuration keeps the tool frame on the horizontal tool plane with its
approach axis horizontal, and sample points along the links stay above the
table top and outside the robot's body (a vertical cylinder):

- tool plane:   z_tool - z_plane = 0
- approach:     R[2, 0] = 0 (tool x-axis has no vertical component)
- table:        z_p - (top_z + r_p) >= 0 for every link sample point p
- body:         (x_p - c_x)^2 + (y_p - c_y)^2 - (R + r_p)^2 >= 0

All are smooth in q. The same functions give the NumPy check used to verify
solutions, so what the solver enforces is what the tests check.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from planner.robot import Robot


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


def _sample_points(robot: Robot, points: list[Any]) -> list[tuple[Any, float, str]]:
    names = [el.name for el in robot.chain]
    out = []
    for seg in robot.data["collision"]["link_points"]:
        a, b = points[names.index(seg["from"])], points[names.index(seg["to"])]
        for frac in seg["fractions"]:
            out.append((a + frac * (b - a), float(seg["radius"]), f"{seg['to']}@{frac}"))
    return out


def _raw_constraints(robot: Robot, points: list[Any], rot: list[list[Any]]) -> list[tuple]:
    """(expression, lo, hi, label) for one configuration; generic over NumPy/CasADi."""
    if robot.kind != "pr2":
        return []
    col = robot.data["collision"]
    top = float(col["table"]["top_z"])
    body = col["body"]
    cx, cy = (float(v) for v in body["center_xy"])
    radius = float(body["radius"])
    tool = points[-1]
    rows: list[tuple] = [
        (tool[2] - robot.tool_plane_z, 0.0, 0.0, "tool_plane"),
        (rot[2][0], 0.0, 0.0, "approach_horizontal"),
    ]
    for p, r, label in _sample_points(robot, points):
        rows.append((p[2] - (top + r), 0.0, np.inf, f"table:{label}"))
        rows.append(
            ((p[0] - cx) ** 2 + (p[1] - cy) ** 2 - (radius + r) ** 2, 0.0, np.inf, f"body:{label}")
        )
    return rows


def configuration_constraints(robot: Robot, q: Any) -> ConstraintSet:
    """Constraints of one configuration ``q`` (CasADi column of length n_q)."""
    pts, rot = robot.frames_ca(q)
    rows = _raw_constraints(robot, [ca.vertcat(*p) for p in pts], rot)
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
    if robot.kind != "pr2":
        return worst
    pts, rot = robot.frames_np(q)
    arrays = [
        np.stack([np.broadcast_to(np.asarray(c, float), q.shape[:1]) for c in p]) for p in pts
    ]
    for expr, lo_b, hi_b, _ in _raw_constraints(robot, arrays, rot):
        e = np.broadcast_to(np.asarray(expr, dtype=float), q.shape[:1])
        worst = np.maximum(worst, np.maximum(lo_b - e, e - hi_b).clip(min=0.0))
    return worst
