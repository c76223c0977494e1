"""Checks shared by the planner tests."""

from __future__ import annotations

import numpy as np

from planner.body import path_violation
from planner.config import Config, from_dict, load_config
from planner.constraints import constraint_violation
from planner.robot import Robot


def assert_valid_trajectory(
    robot: Robot, q: np.ndarray, target: np.ndarray, ee: np.ndarray | None = None
) -> None:
    """Ends on the target (1 mm), within joint limits and the workspace, constraints hold
    (at the waypoints and, by the dense check, between them), ee is FK of q."""
    q = np.asarray(q, dtype=float)
    assert np.linalg.norm(robot.ee_np(q[-1]) - np.asarray(target)) <= 1e-3
    lo, hi = robot.limit_arrays()
    assert np.all(q >= lo - 1e-6) and np.all(q <= hi + 1e-6)
    assert constraint_violation(robot, q).max() <= 1e-5
    assert path_violation(robot, q) <= 1e-5
    ee_q = robot.ee_np(q)
    ws = robot.workspace
    assert np.all(ee_q[1:, 0] >= ws["x"][0] - 1e-6) and np.all(ee_q[1:, 0] <= ws["x"][1] + 1e-6)
    assert np.all(ee_q[1:, 1] >= ws["y"][0] - 1e-6) and np.all(ee_q[1:, 1] <= ws["y"][1] + 1e-6)
    if ee is not None:
        np.testing.assert_allclose(np.asarray(ee), robot.ee_np(q), atol=2e-6)


def small_config(**taskplan: float) -> Config:
    """The tuned config, reduced: coarse grids, 12 waypoints, |S| x |G| = 2 x 4."""
    raw = load_config().to_dict()
    raw["taskplan"].update({"n_starts": 2, "n_targets": 4, **taskplan})
    raw["remp"].update(n_waypoints=12)
    raw["ground_truth"]["resolution"] = {"A": 0.01, "B": 0.01, "C": 0.05}
    return from_dict(raw)
