"""Animation data: waypoints re-timed to a smooth motion at a fixed frame rate.

The waypoints are parametrised by cumulative joint-space arc length and
interpolated with a shape-preserving cubic (PCHIP, so no joint overshoots the
waypoints' range and hence its limits): :func:`planner.curve.joint_curve`, the curve
the dense collision check follows (:func:`planner.body.path_violation`), so the
motion shown is the motion checked. Time follows a minimum-jerk profile
s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 (zero velocity and acceleration at
both ends). The duration is the end-effector path length over ``speed``
(workspace widths per second), clipped to [min_duration, max_duration], and
rounded to whole frames, so ``duration_s == (len(frames) - 1) / fps``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.config import AnimationParams
from planner.curve import joint_curve
from planner.robot import Robot


@dataclass(frozen=True)
class Animation:
    q: np.ndarray  # per-frame configurations, (K + 1, n_q)
    frames: np.ndarray  # per-frame display joints base..tool, (K + 1, n_display, 2)
    fps: int
    duration_s: float


def minimum_jerk(tau: np.ndarray) -> np.ndarray:
    tau = np.clip(tau, 0.0, 1.0)
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)


def animate(robot: Robot, q: np.ndarray, params: AnimationParams) -> Animation:
    """Re-time waypoints ``q`` of shape (N, n_q) to frames at ``params.fps``."""
    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[1] != robot.n_q or len(q) < 2:
        raise ValueError(f"q: expected shape (N >= 2, {robot.n_q}), got {q.shape}")
    curve = joint_curve(q)
    ee = robot.ee_np(q)
    ee_length = float(np.sum(np.linalg.norm(np.diff(ee, axis=0), axis=1)))
    duration = ee_length / (params.speed * robot.workspace_scale)
    duration = float(np.clip(duration, params.min_duration, params.max_duration))
    n_frames = max(1, int(round(duration * params.fps)))
    tau = np.arange(n_frames + 1) / n_frames
    frames_q = curve(minimum_jerk(tau) * curve.length)
    frames_q[-1] = q[-1]
    return Animation(
        q=frames_q,
        frames=robot.display_np(frames_q),
        fps=params.fps,
        duration_s=n_frames / params.fps,
    )
