"""Ground-truth reachability: closed form vs sampling, refinement, PR2 IK, cache, objects."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import distance_transform_edt

from planner.config import GroundTruthParams
from planner.constraints import constraint_violation
from planner.ik import IkSolver
from planner.reachability import (
    classify_points,
    compute_ground_truth,
    ground_truth,
    query_points,
    random_seeds,
    rim_cells,
)
from planner.robot import load_robot

RES = GroundTruthParams().resolution


@pytest.mark.parametrize("name", ["A", "B"])
def test_planar_ground_truth_agrees_with_dense_joint_sampling(name):
    from scipy.spatial import cKDTree

    robot = load_robot(name)
    gt = ground_truth(robot, RES[name])
    lo, hi = robot.limit_arrays()
    q = np.stack(np.meshgrid(*[np.linspace(lo[i], hi[i], 800) for i in range(2)]), -1)
    ee = robot.ee_np(q.reshape(-1, 2))
    # every configuration within the limits reaches a point the classifier calls reachable
    assert classify_points(robot, ee[::37]).all()
    # every node the grid calls reachable has a sampled end-effector position within 1 mm,
    # and an unreachable node with a sample that close is on the boundary (next to a
    # reachable node)
    dist, _ = cKDTree(ee).query(gt.points)
    flat = gt.reachable.ravel()
    assert dist[flat].max() < 1e-3
    boundary = (distance_transform_edt(~gt.reachable) <= 1.5).ravel()
    assert np.all(boundary[~flat & (dist < 1e-3)])


@pytest.mark.parametrize("name", ["A", "B"])
def test_planar_reachable_set_is_a_strict_nonconvex_part_of_the_workspace(name):
    robot = load_robot(name)
    gt = ground_truth(robot, RES[name])
    frac = gt.reachable.mean()
    assert 0.3 <= frac <= 0.7
    # non-convex: the midpoint of some pair of reachable nodes is unreachable
    pts = gt.points[gt.reachable.ravel()]
    rng = np.random.default_rng(0)
    a, b = pts[rng.integers(len(pts), size=2000)], pts[rng.integers(len(pts), size=2000)]
    assert not classify_points(robot, (a + b) / 2).all()


def test_a_and_b_look_different():
    a = ground_truth(load_robot("A"), RES["A"]).reachable
    b = ground_truth(load_robot("B"), RES["B"]).reachable
    assert a.shape == b.shape
    assert (a & b).sum() / (a | b).sum() < 0.5


@pytest.mark.timeout(1800)  # the PR2's two grids with their rim restarts: minutes each
@pytest.mark.parametrize(
    "name, coarse, fine", [("A", 0.005, 0.0025), ("B", 0.005, 0.0025), ("C", 0.05, 0.025)]
)
def test_query_points_do_not_flip_when_the_grid_is_refined(name, coarse, fine):
    robot = load_robot(name)
    qp = query_points(robot)
    exact = classify_points(robot, qp)
    for res in (coarse, fine):
        gt = ground_truth(robot, res, workers=2)
        np.testing.assert_array_equal(gt.nearest(qp), exact, err_msg=f"resolution {res}")
    assert 0 < exact.sum() < len(exact)  # a mix of reachable and unreachable


@pytest.mark.parametrize("name, n", [("A", 36), ("B", 36), ("C", 25)])
def test_query_point_counts(name, n):
    assert query_points(load_robot(name)).shape == (n, 2)


@pytest.mark.parametrize("name", ["A", "B", "C"])
def test_objects_two_of_four_reachable_away_from_the_boundary(name):
    robot = load_robot(name)
    objs = np.array([[o["x"], o["y"]] for o in robot.objects])
    assert len(objs) == 4
    flags = classify_points(robot, objs)
    assert flags.sum() == 2
    # not on the boundary: 1 % of the workspace width around each keeps its answer
    r = 0.01 * robot.workspace_scale
    for p, f in zip(objs, flags, strict=True):
        ring = p + r * np.array([[1, 0], [-1, 0], [0, 1], [0, -1]])
        assert (classify_points(robot, ring) == f).all()


@pytest.mark.timeout(1800)
def test_pr2_reachable_points_have_a_feasible_ik_and_far_points_do_not():
    robot = load_robot("C")
    ik = IkSolver(robot)
    gt = ground_truth(robot, RES["C"], workers=2)
    assert 0.3 <= gt.reachable.mean() <= 0.7
    flat_q = gt.q_ik.reshape(-1, robot.n_q)
    idx = np.flatnonzero(gt.reachable.ravel())[::97]
    for k in idx:
        q = flat_q[k]
        assert constraint_violation(robot, q)[0] < 1e-6
        np.testing.assert_allclose(robot.ee_np(q), gt.points[k], atol=1e-4)
        assert abs(robot.points_np(q)[-1, 2] - robot.tool_plane_z) < 1e-6
    far = np.array([1.0, 1.3])  # 1.5 m from the shoulder
    assert not ik.solve_multi(far, [robot.neutral_q]).reached
    assert not classify_points(robot, far[None])[0]


def test_ground_truth_cache_round_trip(tmp_path):
    robot = load_robot("A")
    first = ground_truth(robot, 0.01, directory=tmp_path)
    second = ground_truth(robot, 0.01, directory=tmp_path)
    assert not first.cached and second.cached
    np.testing.assert_array_equal(first.reachable, second.reachable)
    other = ground_truth(robot, 0.02, directory=tmp_path)
    assert other.reachable.shape != first.reachable.shape
    assert len(list(tmp_path.glob("gt-A-*.npz"))) == 2


def test_pr2_ground_truth_does_not_depend_on_the_number_of_workers():
    robot = load_robot("C")
    one = compute_ground_truth(robot, 0.1, workers=1)
    two = compute_ground_truth(robot, 0.1, workers=2)
    np.testing.assert_array_equal(one.reachable, two.reachable)


@pytest.mark.timeout(1800)
def test_pr2_rim_cells_stay_unreachable_from_other_random_seeds():
    """The rim restarts leave no cell at the rim that other random seeds reach: the
    ground truth's outer boundary is not an artefact of the scan's seeds."""
    robot = load_robot("C")
    gt = ground_truth(robot, RES["C"], workers=2)
    ik = IkSolver(robot)
    rng = np.random.default_rng(7)  # not any cell's own generator
    rim = rim_cells(gt.reachable)
    assert len(rim) > 20
    reached = [
        (int(i), int(j))
        for i, j in rim
        if ik.solve_multi(np.array([gt.xs[i], gt.ys[j]]), random_seeds(robot, 16, rng)).reached
    ]
    assert not reached, f"rim cells reachable from other seeds: {reached}"


def test_rim_cells_are_the_unreachable_neighbours_of_reachable_cells():
    reach = np.zeros((5, 5), dtype=bool)
    reach[2, 2] = True
    cells = {tuple(c) for c in rim_cells(reach)}
    assert cells == {(i, j) for i in (1, 2, 3) for j in (1, 2, 3)} - {(2, 2)}
    assert not len(rim_cells(np.ones((3, 3), dtype=bool)))
