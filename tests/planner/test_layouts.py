"""Seeded object layouts: the boundary distance (checked exactly), counts, the reward."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import small_config

from planner import PlannerError
from planner.layouts import boundary_distance, sample_layouts
from planner.reachability import classify_points, ground_truth
from planner.robot import load_robot
from planner.simulation import LayoutSpec, build_scene, resolve_layouts, simulate


# -- seeded object layouts -----------------------------------------------------------------
@pytest.mark.parametrize(
    ("name", "n", "rings", "n_angles"),
    [("A", 12, (0.2, 0.4, 0.6, 0.8, 0.99), 60), ("B", 12, (0.2, 0.4, 0.6, 0.8, 0.99), 60),
     pytest.param("C", 1, (0.5, 0.99), 8, marks=pytest.mark.slow)],
)  # fmt: skip
def test_layouts_keep_their_distance_to_the_boundary(name, n, rings, n_angles):
    robot = load_robot(name)
    res = small_config().ground_truth.resolution[name]
    gt = ground_truth(robot, res)
    d_min = 0.05
    layouts = sample_layouts(robot, gt, n, seed=7, min_distance=d_min)
    assert len(layouts) == n
    assert layouts == sample_layouts(robot, gt, n, seed=7, min_distance=d_min)
    assert layouts[0] != sample_layouts(robot, gt, 1, seed=8, min_distance=d_min)[0]
    # a disc of radius d_min around each object (other rings than the sampler's own
    # check), classified with the exact classifier, never the grid
    ang = np.linspace(0, 2 * np.pi, n_angles, endpoint=False) + 0.1
    rad = np.array(rings) * d_min
    ring = np.stack([np.outer(rad, np.cos(ang)).ravel(), np.outer(rad, np.sin(ang)).ravel()], 1)
    ws = robot.workspace
    if robot.kind == "planar":
        from scipy.spatial import cKDTree

        lo, hi = robot.limit_arrays()
        g1, g2 = np.meshgrid(np.linspace(lo[0], hi[0], 700), np.linspace(lo[1], hi[1], 700))
        cloud = cKDTree(robot.ee_np(np.stack([g1.ravel(), g2.ravel()], 1)))
    for layout in layouts:
        assert len(layout) == 4
        xy = np.array([[o.x, o.y] for o in layout])
        truth = classify_points(robot, xy)
        assert [bool(v) for v in truth] == [o.reachable for o in layout]
        assert sum(o.reachable for o in layout) == 2
        assert np.all((xy[:, 0] >= ws["x"][0]) & (xy[:, 0] <= ws["x"][1]))
        assert np.all((xy[:, 1] >= ws["y"][0]) & (xy[:, 1] <= ws["y"][1]))
        gaps = np.linalg.norm(xy[:, None] - xy[None], axis=2)[np.triu_indices(4, 1)]
        assert gaps.min() >= 0.03 - 1e-9
        if robot.kind == "planar":
            # unreachable: no configuration within the limits puts the tool within d_min
            # (a dense joint grid; its FK points are < 1 mm apart)
            for o in layout:
                if not o.reachable:
                    assert cloud.query([o.x, o.y])[0] >= d_min - 1e-3
        for o in layout:
            disc = ring + [o.x, o.y]
            inside = (
                (disc[:, 0] >= ws["x"][0])
                & (disc[:, 0] <= ws["x"][1])
                & (disc[:, 1] >= ws["y"][0])
                & (disc[:, 1] <= ws["y"][1])
            )
            assert np.all(classify_points(robot, disc[inside]) == o.reachable)


def test_layouts_refuse_an_impossible_distance():
    robot = load_robot("A")
    gt = ground_truth(robot, 0.01)
    assert boundary_distance(gt).max() < 1.0
    with pytest.raises(PlannerError, match="from the boundary"):
        sample_layouts(robot, gt, 1, min_distance=1.0)


def test_drawing_layouts_says_how_far_it_got_and_draws_the_same():
    robot = load_robot("A")
    gt = ground_truth(robot, 0.01)
    heard: list[int] = []
    told = sample_layouts(robot, gt, 5, seed=3, progress=heard.append)
    assert heard == [1, 2, 3, 4, 5]
    assert told == sample_layouts(robot, gt, 5, seed=3)  # progress changes nothing drawn
    lines: list[str] = []
    resolve_layouts(robot, small_config(), LayoutSpec(n=4, seed=3), lines.append)
    assert lines[0].startswith("A: drawing 4 object layouts") and lines[-1].startswith(
        "A: 4/4 layouts drawn"
    )


def test_simulation_reports_the_reward_over_layouts():
    cfg = small_config()
    spec = LayoutSpec(n=6, seed=1, min_distance=0.05)
    scene = build_scene(load_robot("A"), cfg, spec)
    assert len(scene.layouts) == 6
    out = simulate(
        cfg, robots=["A"], methods=["belief", "traversal"], max_demos=2, n_seeds=3,
        workers=1, layouts=spec,
    )  # fmt: skip
    for method in ("belief", "traversal"):
        rec = out["robots"]["A"][method]
        assert len(rec["reward_layouts"]) == len(rec["reward_layouts_se"]) == 2
        assert all(-2.0 <= v <= 2.0 for v in rec["reward_layouts"])
    assert out["meta"]["layouts"]["n"] == 6
