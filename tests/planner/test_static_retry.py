"""A PR2 static solve that fails toward the cached IK solution at its target is retried
toward the IK solution solved from its start, and the retry's solution passes every check.

The case is one of the traversal's (the end of an earlier demonstration as the start, a
grid node of the 25 mm ground truth as the target, its cached IK solution as the goal):
the cached solution has the upper arm rolled by about pi against the start's, so the
joint-space line to it swings the hand through the table and Ipopt finds no feasible
path from it.
"""

from __future__ import annotations

import numpy as np
from helpers import assert_valid_trajectory

from planner.config import load_config
from planner.ik import ik_solver
from planner.remp import build_remp
from planner.robot import load_robot
from planner.taskplan import Planner

START = [-0.6826, 0.2706, -1.5739, -1.24, -0.038, -0.3949, 0.0]
TARGET = [0.35, 0.625]
CACHED_IK = [0.0779, 0.0248, -3.75, -0.4674, -19.5542, -2.0, 0.0]  # upper arm roll -3.75


def test_a_failed_static_solve_is_retried_toward_the_ik_solution_from_its_start():
    config = load_config().for_robot("C")
    robot = load_robot("C")
    remp = build_remp(robot, config.remp)
    # the start as printed (found on an earlier model of the arm), put onto the tool plane by
    # IK at its own hand position: the same hand position, a nearby arm pose
    rounded = np.array(START)
    hand = robot.ee_np(rounded[None])[0]
    start = ik_solver(robot).solve(hand, rounded).q
    np.testing.assert_allclose(robot.ee_np(start[None])[0], hand, atol=1e-4)
    assert np.abs(start - rounded).max() < 0.1
    target, cached = np.array(TARGET), np.array(CACHED_IK)
    planner = Planner(robot, remp, None, config.belief, start[None], target[None], cached[None])
    b0 = np.full(remp.belief_shape, config.belief.prior)
    # toward the cached solution alone the solve fails ...
    first = remp.solve(start, target, b0, goals=[cached], check=False)
    assert not first.success
    # ... the planner's static solve retries toward the IK solution from the start
    res = planner.solve_static(start, target, cached, check=False)
    assert res.success, res.message
    assert_valid_trajectory(robot, res.q, target, res.ee)
    assert abs(res.q[-1, 2] - cached[2]) > 1.0  # another arm pose than the cached one
