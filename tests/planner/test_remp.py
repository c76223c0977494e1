"""REMP: the NLP's solutions, the belief cost's effect, failures and warm starts."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import assert_valid_trajectory

from planner import belief as bm
from planner.body import collision_model, configuration_gap, path_violation
from planner.config import Config
from planner.reachability import ground_truth
from planner.remp import RempError, build_remp, smooth_belief_np
from planner.robot import load_robot
from planner.taskplan import start_set, target_set

CFG = Config()
_CACHE: dict = {}


# (A PR2 solve goes toward the IK solutions solved from its start, the solve's default, not
# the ground truth's cached one, which can lie on another arm branch than the start's:
# tests/planner/test_static_retry.py covers the planner's retry for that case.)
def setup(name):
    if name not in _CACHE:
        robot = load_robot(name)
        gt = ground_truth(robot, CFG.ground_truth.resolution[name], workers=2)
        remp = build_remp(robot, CFG.remp)
        starts = start_set(robot, CFG.taskplan, CFG.seed)
        targets, target_q = target_set(robot, gt, starts, CFG.taskplan)
        _CACHE[name] = robot, remp, starts, targets, target_q
    return _CACHE[name]


@pytest.mark.parametrize("name", ["A", "B", "C"])
def test_static_and_belief_solutions_are_valid_and_differ(name):
    robot, remp, starts, targets, target_q = setup(name)
    b0 = np.full(remp.belief_shape, 0.5)
    first = remp.solve(starts[0], targets[0], b0)
    assert first.success and first.status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    assert_valid_trajectory(robot, first.q, targets[0], first.ee)
    np.testing.assert_allclose(first.q[0], starts[0])
    belief = bm.belief_after(CFG.belief, remp.belief_points, [first.ee], robot.workspace_scale)
    belief = belief.reshape(remp.belief_shape)
    static = remp.solve(starts[0], targets[1], b0)
    expressive = remp.solve(starts[0], targets[1], belief, init=static.q)
    for res in (static, expressive):
        assert_valid_trajectory(robot, res.q, targets[1], res.ee)
    assert np.abs(expressive.ee - static.ee).max() > 0.01 * robot.workspace_scale
    # the belief trajectory keeps lower belief along its path than the static one
    along = [
        bm.belief_after(CFG.belief, r.ee, [first.ee], robot.workspace_scale).mean()
        for r in (static, expressive)
    ]
    assert along[1] < along[0]


def test_static_cost_gives_the_same_path_from_any_constant_belief():
    robot, remp, starts, targets, _ = setup("A")
    a = remp.solve(starts[0], targets[2], np.full(remp.belief_shape, 0.5))
    b = remp.solve(starts[0], targets[2], np.full(remp.belief_shape, 0.2))
    np.testing.assert_allclose(a.q, b.q, atol=1e-5)


def test_unreachable_target_is_an_error_with_the_solver_status():
    robot, remp, starts, _, _ = setup("A")
    b0 = np.full(remp.belief_shape, 0.5)
    far = np.array([0.0, 0.3])  # beyond the 0.2 m reach
    goal = [np.array([1.5, -0.4])]
    with pytest.raises(RempError, match="solver status") as info:
        remp.solve(starts[0], far, b0, goals=goal)
    assert info.value.status
    res = remp.solve(starts[0], far, b0, goals=goal, check=False)
    assert not res.success and res.status == info.value.status


def test_no_ik_solution_is_reported_not_planned():
    robot, remp, starts, _, _ = setup("A")
    with pytest.raises(RempError, match="ik_failed"):
        remp.solve(starts[0], np.array([0.19, -0.05]), np.full(remp.belief_shape, 0.5))


def test_pr2_trajectory_keeps_the_tool_on_its_plane_and_the_arm_off_table_and_body():
    robot, remp, starts, targets, target_q = setup("C")
    model = collision_model(robot)
    for g in (1, 3):
        res = remp.solve(
            starts[0], targets[g], np.full(remp.belief_shape, 0.5), goals=[target_q[g]]
        )
        pts = robot.points_np(res.q)
        np.testing.assert_allclose(pts[:, -1, 2], robot.tool_plane_z, atol=1e-6)
        top = robot.data["collision"]["table"]["top_z"]
        elbow = [el.name for el in robot.chain].index("r_elbow_flex_joint")
        assert np.all(pts[:, elbow, 2] >= top + 0.05 - 1e-6)
        # every waypoint keeps the clearance from the body and the table ...
        assert configuration_gap(robot, res.q).min() >= model.clearance - 1e-5
        # ... and so does the path between them, by the dense check
        assert path_violation(robot, res.q) <= 1e-5


def test_warm_start_resolve_takes_fewer_iterations():
    robot, remp, starts, targets, target_q = setup("C")
    b0 = np.full(remp.belief_shape, 0.5)
    cold = remp.solve(starts[0], targets[1], b0, goals=[target_q[1]])
    nudged = targets[1] + np.array([0.005, 0.0])
    warm = remp.solve(starts[0], nudged, b0, warm_start=cold)
    assert_valid_trajectory(robot, warm.q, nudged, warm.ee)
    assert warm.iterations < cold.iterations


def test_smooth_belief_interpolant_follows_the_grid():
    robot, remp, *_ = setup("A")
    pts = remp.belief_points
    field = np.sin(pts[:, 0] * 20) * 0.3 + 0.5
    grid = field.reshape(remp.belief_shape)
    approx = smooth_belief_np(remp.belief_xs, remp.belief_ys, grid, pts)
    assert np.abs(approx - field).max() < 0.15
    assert np.corrcoef(approx, field)[0, 1] > 0.95
    # the NLP's CasADi interpolant is the same function
    probe = np.random.default_rng(1).uniform([-0.2, 0.0], [0.2, 0.2], size=(20, 2))
    ours = [float(remp.belief_at(p, grid.ravel(order="F"))) for p in probe]
    np.testing.assert_allclose(
        ours, smooth_belief_np(remp.belief_xs, remp.belief_ys, grid, probe), atol=1e-12
    )


def test_shape_errors_name_the_expected_shape():
    robot, remp, starts, targets, _ = setup("A")
    with pytest.raises(ValueError, match=r"belief: expected shape"):
        remp.solve(starts[0], targets[0], np.zeros(5))
    with pytest.raises(ValueError, match=r"start_q: expected shape \(2,\)"):
        remp.solve(np.zeros(3), targets[0], np.zeros(remp.belief_shape))


@pytest.mark.parametrize("name", ["A", "C"])
def test_a_solve_from_a_guess_near_the_solution_reaches_the_cold_optimum_in_fewer_iterations(
    name,
):
    # A belief solve initialised with the static solution starts Ipopt's barrier small
    # (the "near" start); from the same guess with Ipopt's default barrier it finds the
    # same optimum, in more iterations.
    robot, remp, starts, targets, target_q = setup(name)
    b0 = np.full(remp.belief_shape, 0.5)
    first = remp.solve(starts[0], targets[0], b0)
    belief = bm.belief_after(CFG.belief, remp.belief_points, [first.ee], robot.workspace_scale)
    belief = belief.reshape(remp.belief_shape)
    near_iterations, cold_iterations = 0, 0
    for g in (1, 2):
        static = remp.solve(starts[0], targets[g], b0)
        near = remp.solve(starts[0], targets[g], belief, init=static.q)
        p = np.concatenate([starts[0], targets[g], belief.ravel(order="F")])
        cold = remp._run("base", p, static.q[1:].ravel(), starts[0], targets[g], False)
        assert near.success and cold.success
        assert_valid_trajectory(robot, near.q, targets[g], near.ee)
        assert near.objective == pytest.approx(cold.objective, rel=1e-5)
        np.testing.assert_allclose(near.q, cold.q, atol=1e-3)
        near_iterations += near.iterations
        cold_iterations += cold.iterations
    assert near_iterations < 0.75 * cold_iterations
