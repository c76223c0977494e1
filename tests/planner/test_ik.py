"""The IK solver: built once per robot, and a result that says whether and why."""

from __future__ import annotations

import numpy as np

from planner.ik import REACH_TOLERANCE, ik_solver
from planner.robot import load_robot


def test_one_solver_per_robot_and_process() -> None:
    robot = load_robot("C")
    assert ik_solver(robot) is ik_solver(load_robot("C"))


def test_a_result_says_whether_it_reached_and_why() -> None:
    robot = load_robot("C")
    ik = ik_solver(robot)
    near = robot.ee_np(robot.neutral_q)
    reached = ik.solve(near, robot.neutral_q)
    assert reached.success and reached.distance < REACH_TOLERANCE
    assert reached.message.startswith("reached within")
    far = ik.solve(np.array([1.0, 1.3]), robot.neutral_q)  # 1.5 m from the shoulder
    assert not far.success
    assert "closest approach" in far.message or "no configuration" in far.message
    assert far.status in far.message
