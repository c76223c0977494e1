"""Robot files and forward kinematics (NumPy and CasADi from one description)."""

from __future__ import annotations

import json

import casadi as ca
import numpy as np
import pytest

from planner import PlannerError
from planner.robot import load_robot

RNG = np.random.default_rng(7)


def random_q(robot, n):
    lo, hi = robot.limit_arrays()
    lo = np.where(np.isfinite(lo), lo, -np.pi)
    hi = np.where(np.isfinite(hi), hi, np.pi)
    return lo + RNG.uniform(size=(n, robot.n_q)) * (hi - lo)


@pytest.mark.parametrize("name, l1, l2", [("A", 0.10, 0.10), ("B", 0.13, 0.07)])
def test_two_link_fk_matches_closed_form(name, l1, l2):
    robot = load_robot(name)
    q = random_q(robot, 50)
    x = l1 * np.cos(q[:, 0]) + l2 * np.cos(q[:, 0] + q[:, 1])
    y = l1 * np.sin(q[:, 0]) + l2 * np.sin(q[:, 0] + q[:, 1])
    np.testing.assert_allclose(robot.ee_np(q), np.stack([x, y], 1), atol=1e-12)
    elbow = np.stack([l1 * np.cos(q[:, 0]), l1 * np.sin(q[:, 0])], 1)
    np.testing.assert_allclose(robot.display_np(q)[:, 1], elbow, atol=1e-12)


def _urdf_transform(xyz, axis, angle):
    """Homogeneous transform of a URDF joint (rpy = 0), written independently."""
    t = np.eye(4)
    t[:3, 3] = xyz
    a = np.asarray(axis, float)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    r = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
    rot = np.eye(4)
    rot[:3, :3] = r
    return t @ rot


def test_pr2_fk_matches_urdf_transform_chain():
    robot = load_robot("C")
    torso = 0.1
    joints = [  # from robots/pr2-right-arm.md
        ((0, -0.188, 0), (0, 0, 1)),
        ((0.1, 0, 0), (0, 1, 0)),
        ((0, 0, 0), (1, 0, 0)),
        ((0.4, 0, 0), (0, 1, 0)),
        ((0, 0, 0), (1, 0, 0)),
        ((0.321, 0, 0), (0, 1, 0)),
        ((0, 0, 0), (1, 0, 0)),
    ]
    for q in random_q(robot, 20):
        t = _urdf_transform((0, 0, 0.051), (0, 0, 1), 0.0)
        t = t @ _urdf_transform((-0.05, 0, 0.739675 + torso), (0, 0, 1), 0.0)
        for (xyz, axis), qi in zip(joints, q, strict=True):
            t = t @ _urdf_transform(xyz, axis, qi)
        tool = t @ np.array([0.18, 0, 0, 1.0])
        np.testing.assert_allclose(robot.points_np(q)[-1], tool[:3], atol=1e-12)
        # workspace frame: (x, y) = (-y_bf, x_bf)
        np.testing.assert_allclose(robot.ee_np(q), [-tool[1], tool[0]], atol=1e-12)
        _, rot = robot.frames_np(q)
        np.testing.assert_allclose(np.array(rot, dtype=float), t[:3, :3], atol=1e-12)


def test_pr2_shoulder_pan_axis_position():
    robot = load_robot("C")
    pan = robot.points_np(robot.neutral_q)[2]
    np.testing.assert_allclose(pan, [-0.05, -0.188, 0.790675 + 0.1], atol=1e-12)


@pytest.mark.parametrize("name", ["A", "B", "C"])
def test_casadi_fk_equals_numpy_fk(name):
    robot = load_robot(name)
    f = robot.ee_function()
    for q in random_q(robot, 10):
        np.testing.assert_allclose(np.asarray(f(q)).ravel(), robot.ee_np(q), atol=1e-12)


@pytest.mark.parametrize("name", ["A", "B", "C"])
def test_casadi_jacobian_matches_finite_differences(name):
    robot = load_robot(name)
    q = ca.SX.sym("q", robot.n_q)
    jac = ca.Function("J", [q], [ca.jacobian(robot.ee_ca(q), q)])
    h = 1e-6
    for q0 in random_q(robot, 5):
        fd = np.stack(
            [
                (robot.ee_np(q0 + h * e) - robot.ee_np(q0 - h * e)) / (2 * h)
                for e in np.eye(robot.n_q)
            ],
            axis=1,
        )
        np.testing.assert_allclose(np.asarray(jac(q0)), fd, atol=1e-7)


def test_robot_files_use_null_for_unbounded_joints():
    robot = load_robot("C")
    text = robot.path.read_text()
    assert "Infinity" not in text
    continuous = [el for el in json.loads(text)["chain"] if el["type"] == "continuous"]
    assert [el["name"] for el in continuous] == ["r_forearm_roll_joint", "r_wrist_roll_joint"]
    assert all(el["limits"] == [None, None] for el in continuous)
    lo, hi = robot.limit_arrays()
    assert np.isinf(lo[4]) and np.isinf(hi[6])
    # soft limits from the URDF
    assert robot.joint_limits[0] == (-2.1354, 0.5646)
    assert robot.joint_limits[3] == (-2.1213, -0.15)


def test_shape_errors_name_the_expected_shape():
    robot = load_robot("A")
    with pytest.raises(ValueError, match=r"expected shape \(\.\.\., 2\)"):
        robot.ee_np(np.zeros(3))
    with pytest.raises(PlannerError, match="robot file not found"):
        load_robot("Z")
