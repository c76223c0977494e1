"""The joint-space curve a trajectory's waypoints define: the one the animation plays and
the dense collision check follows (:mod:`planner.animation`, :func:`planner.body.path_violation`).

The waypoints (repeated ones dropped) are parametrised by cumulative joint-space arc
length ``s`` and interpolated joint by joint with a shape-preserving cubic (PCHIP,
``scipy.interpolate.PchipInterpolator``). Between two consecutive waypoints every joint
is monotone (PCHIP's end slopes have the sign of the segment's secant, or are zero, and
are at most three times its size), so it stays within its values at the two waypoints
and its total variation over the segment is its change ``|q_j(s_{i+1}) - q_j(s_i)|``:
the joint-space line between them has the same variation, but not the same path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import PchipInterpolator

REPEATED = 1e-9  # joint-space distance below which a waypoint repeats the previous one


@dataclass(frozen=True)
class JointCurve:
    """``knots`` (K,): arc length at the kept waypoints ``waypoints`` (K, n_q)."""

    knots: np.ndarray
    waypoints: np.ndarray
    _spline: PchipInterpolator | None

    @property
    def length(self) -> float:
        return float(self.knots[-1])

    def __call__(self, s: np.ndarray) -> np.ndarray:
        """Configurations at arc lengths ``s`` (M,), shape (M, n_q)."""
        s = np.asarray(s, dtype=float)
        if self._spline is None:
            return np.repeat(self.waypoints[:1], len(s), axis=0)
        return np.asarray(self._spline(np.clip(s, 0.0, self.length)))


def joint_curve(q: np.ndarray) -> JointCurve:
    """The PCHIP curve through waypoints ``q`` (N, n_q), N >= 1."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    seg = np.linalg.norm(np.diff(q, axis=0), axis=1)
    keep = np.concatenate([[True], seg > REPEATED])
    qk = q[keep]
    s = np.concatenate([[0.0], np.cumsum(seg[seg > REPEATED])])
    spline = PchipInterpolator(s, qk, axis=0) if len(qk) >= 2 else None
    return JointCurve(s, qk, spline)
