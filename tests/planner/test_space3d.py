"""Robots in 3D (``workspace.space = "3d"``): the hand free in a box above the table.

The shipped 3D robots are C3d (the PR2's right arm: robot C's chain, body and table) and
panda3d (robot panda's). What holds here: a 3D file is checked; query points stand on
three heights; distances, the belief interpolant, the ground truth and REMP work in 3D
with the same meaning as on the plane; and the lowest layer of C3d, at C's tool plane,
reaches everything C reaches there (the hand free only lifts constraints).
"""

from __future__ import annotations

import copy
import json
from functools import cache

import casadi as ca
import numpy as np
import pytest

from planner import PlannerError
from planner import belief as bm
from planner.body import path_violation
from planner.config import Config, GroundTruthParams
from planner.constraints import constraint_violation
from planner.reachability import classify_points, ground_truth, query_points
from planner.remp import Remp, smooth_belief_np
from planner.robot import ROBOTS_DIR, load_robot, robot_from_data

CFG = Config()
COARSE = 0.2  # m: the C3d grid these tests compute (9 x 6 x 4 nodes)


def _c3d_data() -> dict:
    return json.loads((ROBOTS_DIR / "C3d.json").read_text())


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        (lambda d: d.update(tool_plane={"z": 0.78}), "leaves the hand free in 3D"),
        (lambda d: d["query_grid"].update(nz=2), "at >= 3 heights"),
        (lambda d: d["objects"][0].pop("z"), "object 'o1' needs a height z"),
        (lambda d: d["workspace"].update(space="4d"), "is not '2d' or '3d'"),
        (lambda d: d["workspace"].pop("z"), "workspace.z expected [lo, hi]"),
        (lambda d: d.update(workspace_from_base=[[0, -1, 0], [1, 0, 0]]), "of shape (3, 3)"),
        (lambda d: d.update(kind="planar"), "a planar arm has no 3D workspace"),
    ],
)
def test_a_3d_robot_file_that_does_not_hold_together_is_refused_with_the_reason(change, reason):
    data = _c3d_data()
    robot_from_data(copy.deepcopy(data), ROBOTS_DIR / "C3d.json")  # as shipped: accepted
    change(data)
    with pytest.raises(PlannerError, match="C3d") as err:
        robot_from_data(data, ROBOTS_DIR / "C3d.json")
    assert reason in str(err.value)


@pytest.mark.parametrize("name", ["C3d", "panda3d"])
def test_3d_query_points_fill_the_box_on_three_heights_layer_by_layer(name):
    robot = load_robot(name)
    qp = query_points(robot)
    spec = robot.data["query_grid"]
    nx, ny, nz = spec["nx"], spec["ny"], spec["nz"]
    assert qp.shape == (nx * ny * nz, 3)
    heights = np.unique(qp[:, 2])
    assert len(heights) == nz >= 3
    for k, key in enumerate("xyz"):
        lo, hi = robot.workspace[key]
        assert lo < qp[:, k].min() and qp[:, k].max() < hi
    # index = (k * ny + j) * nx + i: the x index runs fastest, the height slowest
    assert (np.diff(qp[:nx, 0]) > 0).all() and np.ptp(qp[: nx * ny, 2]) == 0
    assert qp[nx * ny, 2] > qp[0, 2]
    # the 2D robot's query points are its own: 25, two coordinates
    assert query_points(load_robot("C")).shape == (25, 2)


def test_3d_distance_to_a_path_is_the_distance_to_its_densely_sampled_segments():
    rng = np.random.default_rng(5)
    points = rng.uniform(-1, 1, (40, 3))
    path = np.cumsum(rng.normal(0, 0.3, (6, 3)), axis=0)
    t = np.linspace(0, 1, 4001)[:, None]
    dense = np.concatenate([a + t * (b - a) for a, b in zip(path[:-1], path[1:], strict=True)])
    want = ((points[:, None] - dense[None]) ** 2).sum(-1).min(1)
    got = bm.squared_distance_to_path(points, path)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-7)
    # a path and points on a plane z = 0: the plane's own distances
    flat = bm.squared_distance_to_path(points[:, :2], path[:, :2])
    on_plane = bm.squared_distance_to_path(
        np.c_[points[:, :2], np.zeros(40)], np.c_[path[:, :2], np.zeros(6)]
    )
    np.testing.assert_allclose(on_plane, flat, rtol=1e-12, atol=1e-15)
    with pytest.raises(ValueError, match=r"expected shape \(K, 3\)"):
        bm.squared_distance_to_path(points, path[:, :2])


@cache
def _remp(name: str) -> Remp:
    return Remp(load_robot(name), CFG.remp)


def test_the_3d_belief_interpolant_is_its_numpy_twin_and_reads_the_height():
    remp = _remp("C3d")
    assert remp.belief_zs is not None and len(remp.belief_shape) == 3
    assert remp.belief_points.shape == (int(np.prod(remp.belief_shape)), 3)
    rng = np.random.default_rng(2)
    grid = rng.uniform(0, 1, remp.belief_shape)
    probe = np.c_[
        rng.uniform(*remp.robot.workspace["x"], 30),
        rng.uniform(*remp.robot.workspace["y"], 30),
        rng.uniform(*remp.robot.workspace["z"], 30),
    ]
    ours = np.array([float(remp.belief_at(p, ca.DM(grid.ravel(order="F")))) for p in probe])
    twin = smooth_belief_np(remp.belief_xs, remp.belief_ys, grid, probe, zs=remp.belief_zs)
    np.testing.assert_allclose(ours, twin, atol=1e-12)
    # a belief that is 1 on the top layers and 0 below reads high up and low down
    layered = np.zeros(remp.belief_shape)
    layered[:, :, -2:] = 1.0
    low, high = probe.copy(), probe.copy()
    low[:, 2], high[:, 2] = remp.belief_zs[0], remp.belief_zs[-1]
    twin_low = smooth_belief_np(remp.belief_xs, remp.belief_ys, layered, low, zs=remp.belief_zs)
    twin_high = smooth_belief_np(remp.belief_xs, remp.belief_ys, layered, high, zs=remp.belief_zs)
    assert twin_low.max() < 0.1 < 0.9 < twin_high.min()


@pytest.fixture(scope="module")
def c3d_truth(planner_cache_dir):
    robot = load_robot("C3d")
    return robot, ground_truth(robot, COARSE, workers=2, directory=planner_cache_dir)


@pytest.mark.timeout(1800)
def test_the_3d_ground_truth_is_reached_clear_of_the_table_and_body(c3d_truth):
    robot, gt = c3d_truth
    assert gt.reachable.shape == (9, 6, 4) and gt.zs is not None
    assert gt.points.shape == (9 * 6 * 4, 3)
    assert 0.2 <= gt.reachable.mean() <= 0.7
    # the heights matter: some column is reached at one height and not at another
    assert (gt.reachable.any(axis=2) & ~gt.reachable.all(axis=2)).any()
    flat_q = gt.q_ik.reshape(-1, robot.n_q)
    for k in np.flatnonzero(gt.reachable.ravel())[::3]:
        q = flat_q[k]
        assert constraint_violation(robot, q)[0] < 1e-6
        np.testing.assert_allclose(robot.ee_np(q), gt.points[k], atol=1e-4)
    assert np.isnan(flat_q[~gt.reachable.ravel()]).all()
    # 1.6 m from the shoulder: out of reach at every height
    far = np.array([[-0.6, 1.3, z] for z in gt.zs])
    assert not classify_points(robot, far).any()
    assert not gt.nearest(far).any()


@pytest.mark.timeout(1800)
def test_the_lowest_3d_layer_reaches_all_that_c_reaches_on_its_tool_plane(c3d_truth):
    robot, gt = c3d_truth
    c = load_robot("C")
    plane = ground_truth(c, GroundTruthParams().resolution["C"], workers=2)
    assert np.isclose(gt.zs[0] - robot.data["workspace_origin"][2], c.tool_plane_z)
    nodes = gt.points[gt.points[:, 2] == gt.zs[0]]
    on_c = plane.nearest(nodes[:, :2])
    here = gt.reachable[:, :, 0].ravel()
    assert on_c.sum() >= 5
    assert (here | ~on_c).all(), "a node C reaches on its plane is unreachable in 3D"


@pytest.mark.timeout(1800)
def test_a_3d_remp_path_ends_at_its_target_inside_the_box_clear_of_the_table_and_body(
    c3d_truth,
):
    robot, gt = c3d_truth
    remp = _remp("C3d")
    start = robot.neutral_q
    reachable = gt.points[gt.reachable.ravel()]
    # a target up on the highest reachable layer, away from the start's hand
    high = reachable[reachable[:, 2] == reachable[:, 2].max()]
    target = high[np.argmax(np.linalg.norm(high - robot.ee_np(start), axis=1))]
    goal = gt.q_ik.reshape(-1, robot.n_q)[np.flatnonzero((gt.points == target).all(axis=1))[0]]
    b0 = np.full(remp.belief_shape, CFG.belief.prior)
    static = remp.solve(start, target, b0, goals=[goal]).raise_for_status()
    assert static.ee.shape == (CFG.remp.n_waypoints, 3)
    np.testing.assert_allclose(static.ee[-1], target, atol=1e-6)
    assert constraint_violation(robot, static.q).max() < 1e-6
    assert path_violation(robot, static.q) == 0.0
    # under a belief formed by one demonstration the path goes elsewhere, inside the box
    belief = bm.belief_after(CFG.belief, remp.belief_points, [static.ee], robot.workspace_scale)
    moved = remp.solve(start, target, belief.reshape(remp.belief_shape), init=static.q)
    moved.raise_for_status()
    np.testing.assert_allclose(moved.ee[-1], target, atol=1e-6)
    assert np.abs(moved.ee - static.ee).max() > 0.05
    lo = np.array([robot.workspace[k][0] for k in "xyz"])
    hi = np.array([robot.workspace[k][1] for k in "xyz"])
    assert (moved.ee >= lo - 1e-6).all() and (moved.ee <= hi + 1e-6).all()
    assert path_violation(robot, moved.q) == 0.0
    seen = smooth_belief_np(
        remp.belief_xs, remp.belief_ys, belief.reshape(remp.belief_shape), moved.ee, remp.belief_zs
    )
    seen_static = smooth_belief_np(
        remp.belief_xs,
        remp.belief_ys,
        belief.reshape(remp.belief_shape),
        static.ee,
        remp.belief_zs,
    )
    assert seen[1:].mean() < seen_static[1:].mean()  # it shows what was not yet seen


@pytest.mark.parametrize("name", ["C3d", "panda3d"])
def test_the_3d_game_has_objects_on_two_heights_two_of_them_reachable(name):
    robot = load_robot(name)
    pts = np.array([[o["x"], o["y"], o["z"]] for o in robot.objects])
    assert len(np.unique(pts[:, 2])) >= 2
    reach = classify_points(robot, pts)
    assert reach.sum() == 2 and len(reach) == 4
    # reachable and unreachable objects on each height
    for z in np.unique(pts[:, 2]):
        assert set(reach[pts[:, 2] == z]) == {True, False}
