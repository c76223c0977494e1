"""The simulation study: its measures, its JSON (docs/protocol.md, section 2), its ordering."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from planner import PlannerError
from planner.belief import BeliefModel
from planner.config import Config, from_dict, load_config
from planner.game import GameObject
from planner.robot import load_robot
from planner.simulation import (
    Scene,
    build_scene,
    mean_and_se,
    measures_after_each,
    simulate,
)


def reduced_config(**taskplan: float) -> Config:
    """The default (tuned) config, smaller: fewer candidates and waypoints, coarser grids.

    Everything stays real: the same robots, ground truth, belief model, REMP solves
    and greedy task planning.
    """
    raw = load_config().to_dict()
    raw["taskplan"].update({"n_targets": 6, **taskplan})
    raw["remp"].update(n_waypoints=12)
    raw["ground_truth"]["resolution"] = {"A": 0.01, "B": 0.01, "C": 0.05}
    return from_dict(raw)


def toy_scene() -> Scene:
    xs = np.linspace(0.0, 1.0, 11)
    grid = np.array([[x, y] for x in xs for y in xs])
    truth = grid[:, 0] < 0.5
    queries = np.array([[0.25, 0.5], [0.75, 0.5]])
    objects = (
        GameObject("a", 0.1, 0.5, "red", True),
        GameObject("b", 0.3, 0.2, "blue", True),
        GameObject("c", 0.9, 0.5, "green", False),
        GameObject("d", 0.8, 0.8, "yellow", False),
    )
    return Scene("toy", grid, truth, queries, queries[:, 0] < 0.5, objects, scale=1.0)


def test_mean_and_se() -> None:
    mean, se = mean_and_se([[1.0, 2.0], [3.0, 2.0]])
    assert mean == [2.0, 2.0]
    assert se == pytest.approx([np.std([1, 3], ddof=1) / np.sqrt(2), 0.0])
    with pytest.raises(ValueError):
        mean_and_se([])


def test_scene_checks_shapes() -> None:
    s = toy_scene()
    with pytest.raises(ValueError, match="grid"):
        Scene("x", s.grid_points, s.grid_truth[:-1], s.query_points, s.query_truth, (), 1.0)


def test_measures_follow_the_demonstrations() -> None:
    scene = toy_scene()
    model = BeliefModel()
    inside = np.array([[0.1, 0.1], [0.1, 0.9], [0.4, 0.9], [0.4, 0.1]])
    out = measures_after_each(scene, model, [inside[:2], inside], temperature=0.5)
    assert set(out) == {"iou", "iou_queries", "reward"}
    assert all(len(v) == 2 for v in out.values())
    assert 0.0 < out["iou"][0] <= out["iou"][1] <= 1.0
    # covering the reachable half lets the human leave the reachable objects to the robot
    assert out["reward"][1] > 0.5
    outside = np.array([[0.9, 0.1], [0.9, 0.9]])
    wrong = measures_after_each(scene, model, [outside], temperature=0.5)
    assert wrong["reward"][0] < out["reward"][1]


def test_scene_of_a_real_robot() -> None:
    cfg = reduced_config()
    scene = build_scene(load_robot("A"), cfg)
    assert scene.query_points.shape == (36, 2)
    assert len(scene.objects) == 4 and sum(o.reachable for o in scene.objects) == 2
    assert 0.2 < scene.grid_truth.mean() < 0.8


def test_bad_arguments() -> None:
    with pytest.raises(PlannerError, match="unknown method"):
        simulate(reduced_config(), robots=["A"], methods=["belief", "nope"])
    with pytest.raises(PlannerError, match="max_demos"):
        simulate(reduced_config(), robots=["A"], max_demos=0)


@pytest.mark.slow
def test_traversal_is_independent_of_the_worker_count() -> None:
    cfg = reduced_config()
    one = simulate(cfg, robots=["A"], methods=["traversal"], max_demos=2, n_seeds=12, workers=1)
    two = simulate(cfg, robots=["A"], methods=["traversal"], max_demos=2, n_seeds=12, workers=2)
    assert one["robots"] == two["robots"]
    trav = one["robots"]["A"]["traversal"]
    assert trav["n_seeds"] == 12
    assert set(trav) >= {"iou", "iou_se", "iou_queries", "reward"}
    assert all(len(v) == 2 for k, v in trav.items() if k != "n_seeds")


@pytest.mark.slow
def test_cli_writes_the_json_and_the_figures(tmp_path: Path) -> None:
    from planner.cli import main

    cfg_path = tmp_path / "config.json"
    cfg_path.write_text(json.dumps(reduced_config().to_dict()))
    out = tmp_path / "sim.json"
    args = "simulate --robots A --methods belief,static,traversal --max-demos 2 --seeds 3"
    extra = ["--config", str(cfg_path), "--json", str(out), "--plot", str(tmp_path / "fig")]
    code = main([*args.split(), *extra, "--quiet"])
    assert code == 0
    data = json.loads(out.read_text())
    a = data["robots"]["A"]
    assert set(a) == {"belief", "static", "traversal"}
    for method in ("belief", "static"):
        assert set(a[method]) == {"iou", "iou_queries", "reward"}
        assert all(len(v) == 2 for v in a[method].values())
    assert len(a["traversal"]["iou_se"]) == 2
    for measure in ("iou", "reward"):
        for ext in ("png", "svg"):
            assert (tmp_path / "fig" / f"simulation_{measure}.{ext}").stat().st_size > 1000


# -- acceptance: the paper's ordering on a reduced but real configuration ----------------
@pytest.fixture(scope="module")
def reduced_results() -> dict:
    return simulate(reduced_config(), robots=["A", "B", "C"], max_demos=4, n_seeds=20, workers=2)


@pytest.mark.slow
@pytest.mark.parametrize("robot", ["A", "B", "C"])
def test_belief_beats_the_baselines_after_four_demos(reduced_results: dict, robot: str) -> None:
    r = reduced_results["robots"][robot]
    belief, static, traversal = r["belief"]["iou"], r["static"]["iou"], r["traversal"]["iou"]
    assert belief[3] > static[3], (robot, belief, static)
    assert belief[3] > traversal[3], (robot, belief, traversal)
    assert belief[3] > belief[0], (robot, belief)
