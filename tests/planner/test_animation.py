"""Animation re-timing."""

from __future__ import annotations

import numpy as np

from planner.animation import animate, minimum_jerk
from planner.config import AnimationParams
from planner.robot import load_robot


def test_minimum_jerk_profile_endpoints():
    tau = np.linspace(0, 1, 101)
    s = minimum_jerk(tau)
    assert s[0] == 0 and s[-1] == 1 and np.all(np.diff(s) >= 0)
    h = 1e-4
    assert abs((minimum_jerk(np.array([h]))[0] - 0) / h) < 1e-6  # zero start velocity


def test_frames_at_fixed_rate_from_first_to_last_waypoint():
    robot = load_robot("C")
    lo, hi = robot.limit_arrays()
    q = np.linspace(
        robot.neutral_q, robot.neutral_q + np.array([0.5, 0.2, 0.3, -0.3, 0, 0.2, 0]), 20
    )
    params = AnimationParams()
    anim = animate(robot, q, params)
    assert anim.fps == params.fps
    assert anim.duration_s == (len(anim.frames) - 1) / anim.fps
    assert params.min_duration - 1e-9 <= anim.duration_s <= params.max_duration + 1e-9
    assert anim.frames.shape == (len(anim.frames), 5, 2)
    np.testing.assert_allclose(anim.frames[0], robot.display_np(q[0]), atol=1e-9)
    np.testing.assert_allclose(anim.frames[-1], robot.display_np(q[-1]), atol=1e-9)
    assert np.all(anim.q >= np.minimum(q.min(0), q.max(0)) - 1e-9)
    # smooth: the tool starts and ends slowly
    step = np.linalg.norm(np.diff(anim.frames[:, -1], axis=0), axis=1)
    assert step[0] < step[len(step) // 2] and step[-1] < step[len(step) // 2]


def test_duration_grows_with_path_length_within_bounds():
    robot = load_robot("A")
    short = animate(robot, np.linspace([1.4, -1.4], [1.5, -1.4], 10), AnimationParams())
    long = animate(robot, np.linspace([0.5, -1.4], [2.4, -1.0], 10), AnimationParams())
    assert short.duration_s == AnimationParams().min_duration
    assert long.duration_s > short.duration_s
