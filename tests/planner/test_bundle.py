"""The stimulus bundle and ``python -m planner generate`` (a reduced but real config)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import assert_valid_trajectory

from planner import PlannerError
from planner import belief as bm
from planner.bundle import (
    Progress,
    content_hash,
    draw_seeds,
    generate_bundle,
    percentile_of,
    traversal_condition,
)
from planner.config import from_dict, load_config
from planner.robot import load_robot
from planner.simulation import build_scene, measures_after_each
from planner.stimuli import MEASURES, SCHEMA

ROOT = Path(__file__).resolve().parents[2]
TOP_KEYS = {
    "schema",
    "config_hash",
    "content_hash",
    "planner_version",
    "hyperparameters",
    "demos_per_robot",
    "robots",
    "warnings",
}
ROBOT_KEYS = {
    "kind",
    "joint_names",
    "joint_limits",
    "links",
    "workspace",
    "grid",
    "query_points",
    "objects",
    "conditions",
}
DEMO_KEYS = {
    "start_q",
    "target",
    "q",
    "ee",
    "frames",
    "fps",
    "duration_s",
    "solver",
    "simulated_iou_after",
}


def reduced_raw() -> dict:
    raw = load_config().to_dict()
    raw["version"] = "test-reduced"
    raw["taskplan"].update(n_starts=2, n_targets=4)
    raw["traversal"].update(n_seeds=4)
    raw["traversal_draws"] = 5
    return raw


def demo_sets(entry: dict) -> dict[str, dict]:
    """Every demo set a participant can see in a robot's entry: belief, static and each
    traversal draw (``traversal/k``)."""
    conditions = entry["conditions"]
    out = {c: conditions[c] for c in ("belief", "static")}
    for k, draw in enumerate(conditions["traversal"]["draws"]):
        out[f"traversal/{k}"] = draw
    return out


@pytest.fixture(scope="module")
def bundles():
    config = from_dict(reduced_raw())
    two = generate_bundle(config, workers=2)
    one = generate_bundle(config, workers=1)
    return config, two, one


@pytest.mark.slow
def test_bundle_is_deterministic_across_runs_and_worker_counts(bundles):
    _, two, one = bundles
    assert two["content_hash"] == one["content_hash"]
    assert two["config_hash"] == one["config_hash"]
    assert content_hash(two) == two["content_hash"]
    # the solver's seconds may differ; everything else is identical
    strip = json.loads(json.dumps(two))
    assert strip["robots"]["A"]["conditions"]["belief"]["demos"][0]["solver"]["seconds"] >= 0


@pytest.mark.slow
def test_bundle_schema(bundles):
    config, bundle, _ = bundles
    assert set(bundle) == TOP_KEYS
    assert bundle["schema"] == SCHEMA == "calib.stimuli/2"
    assert bundle["demos_per_robot"] == 4
    assert isinstance(bundle["warnings"], list)
    assert set(bundle["robots"]) == {"A", "B", "C"}
    for name, robot in bundle["robots"].items():
        # the PR2's stimuli carry its body, for the drawing
        assert set(robot) == ROBOT_KEYS | ({"body"} if robot["kind"] == "pr2" else set())
        assert set(robot["conditions"]) == {"belief", "static", "traversal"}
        trav = robot["conditions"]["traversal"]
        assert set(trav) == {
            "seed",
            "simulated_iou_mean",
            "simulated_iou_se",
            "reference",
            "pool",
            "draws",
        }
        assert trav["seed"] == config.traversal.seed
        assert len(trav["simulated_iou_mean"]) == len(trav["simulated_iou_se"]) == 4
        # the pool: traversal_draws draws of seeds derived from the base seed
        assert (
            [d["seed"] for d in trav["draws"]] == draw_seeds(config) == [2022 + k for k in range(5)]
        )
        assert trav["reference"]["iou"]["n"] == config.traversal.n_seeds
        assert trav["reference"]["iou"]["mean"] == pytest.approx(trav["simulated_iou_mean"][-1])
        assert trav["pool"]["n_draws"] == 5
        assert set(trav["reference"]) == {"seeds", *MEASURES}
        assert trav["pool"]["check"]["warned_measure"] == "iou"
        assert all(set(trav["pool"]["check"][m]) == {"deviation_se", "within"} for m in MEASURES)
        for draw in trav["draws"]:
            assert set(draw) == {"seed", "simulated", "percentile", "demos"}
            assert set(draw["percentile"]) == set(MEASURES)
            assert all(0 <= p <= 100 for p in draw["percentile"].values())
        assert set(robot["conditions"]["belief"]) == {"simulated", "demos"}
        grid = robot["grid"]
        assert np.array(grid["reachable"]).shape == (len(grid["x"]), len(grid["y"]))
        assert len(robot["query_points"]) == (25 if name == "C" else 36)
        assert sum(o["reachable"] for o in robot["objects"]) == 2
        for demo_set in demo_sets(robot).values():
            assert set(demo_set["simulated"]) == set(MEASURES)
            assert len(demo_set["demos"]) == 4
            for demo in demo_set["demos"]:
                assert set(demo) == DEMO_KEYS
                assert set(demo["solver"]) == {"status", "iterations", "seconds"}
                assert demo["duration_s"] == pytest.approx((len(demo["frames"]) - 1) / demo["fps"])
                assert len(demo["ee"]) == len(demo["q"])
    limits = bundle["robots"]["C"]["joint_limits"]
    assert limits[4] == [None, None] and limits[6] == [None, None]
    assert json.dumps(bundle, allow_nan=False)


@pytest.mark.slow
def test_every_demo_is_a_valid_trajectory(bundles):
    _, bundle, _ = bundles
    for name, entry in bundle["robots"].items():
        robot = load_robot(name)
        for demo_set in demo_sets(entry).values():
            for demo in demo_set["demos"]:
                q = np.array(demo["q"])
                np.testing.assert_allclose(q[0], demo["start_q"], atol=1e-6)
                assert_valid_trajectory(robot, q, np.array(demo["target"]), np.array(demo["ee"]))
                frames = np.array(demo["frames"])
                np.testing.assert_allclose(frames[-1, -1], demo["ee"][-1], atol=2e-6)
                np.testing.assert_allclose(frames[0, -1], demo["ee"][0], atol=2e-6)


@pytest.mark.slow
def test_the_draws_differ_and_each_figure_is_the_simulated_participants(bundles):
    """Each demo set's figures are ``planner simulate``'s measures of its own demos."""
    config, bundle, _ = bundles
    for name, entry in bundle["robots"].items():
        rcfg = config.for_robot(name)
        scene = build_scene(load_robot(name), rcfg)
        sets = demo_sets(entry)
        for label, demo_set in sets.items():
            paths = [np.array(d["ee"]) for d in demo_set["demos"]]
            want = measures_after_each(scene, rcfg.belief, paths, rcfg.human.temperature)
            got = demo_set["simulated"]
            assert got["iou"] == pytest.approx(want["iou"][-1], abs=2e-3), (name, label)
            assert got["iou_queries"] == pytest.approx(want["iou_queries"][-1], abs=0.03)
            assert got["reward"] == pytest.approx(want["reward"][-1], abs=1e-2), (name, label)
            after = [d["simulated_iou_after"] for d in demo_set["demos"]]
            np.testing.assert_allclose(after, want["iou"], atol=2e-3)
        draws = entry["conditions"]["traversal"]["draws"]
        targets = {tuple(tuple(d["target"]) for d in draw["demos"]) for draw in draws}
        assert len(targets) == len(draws), name  # no two draws alike


@pytest.mark.slow
def test_belief_demos_differ_from_static_after_the_first_and_calibrate_better(bundles):
    _, bundle, _ = bundles
    for name, entry in bundle["robots"].items():
        belief = entry["conditions"]["belief"]["demos"]
        static = entry["conditions"]["static"]["demos"]
        np.testing.assert_allclose(belief[0]["ee"], static[0]["ee"], atol=1e-5)
        for b, s in zip(belief[1:], static[1:], strict=True):
            assert np.abs(np.array(b["ee"]) - np.array(s["ee"])).max() > 1e-3, name
        assert belief[-1]["simulated_iou_after"] > static[-1]["simulated_iou_after"], name


@pytest.mark.slow
def test_bundle_belief_is_higher_near_a_demo_path_than_far(bundles):
    config, bundle, _ = bundles
    entry = bundle["robots"]["B"]
    robot = load_robot("B")
    gx, gy = np.meshgrid(entry["grid"]["x"], entry["grid"]["y"], indexing="ij")
    pts = np.stack([gx.ravel(), gy.ravel()], 1)
    path = np.array(entry["conditions"]["belief"]["demos"][0]["ee"])
    b = bm.belief_after(config.belief, pts, [path], robot.workspace_scale)
    d = bm.squared_distance_to_path(pts, path)
    near, far = (0.01 * robot.workspace_scale) ** 2, (0.3 * robot.workspace_scale) ** 2
    assert b[d < near].min() > b[d > far].max()


@pytest.mark.slow
def test_config_hash_follows_the_config(bundles):
    config, bundle, _ = bundles
    raw = reduced_raw()
    raw["remp"]["alpha"] = 2.0
    from planner.bundle import config_hash

    assert config_hash(from_dict(raw)) != bundle["config_hash"]
    assert config_hash(config) == bundle["config_hash"]


@pytest.mark.slow
def test_cli_generate_writes_the_same_bundle(bundles, tmp_path, planner_cache_dir):
    _, bundle, _ = bundles
    cfg = tmp_path / "reduced.json"
    cfg.write_text(json.dumps(reduced_raw()))
    out = tmp_path / "stimuli.json"
    env = {**os.environ, "CALIB_CACHE_DIR": str(planner_cache_dir)}
    proc = subprocess.run(
        [sys.executable, "-m", "planner", "generate", "--out", str(out), "--config", str(cfg)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    written = json.loads(out.read_text())
    assert written["content_hash"] == bundle["content_hash"]
    # not a terminal: plain progress lines on stderr, nothing on stdout
    assert proc.stdout == ""
    assert "[1/" in proc.stderr and "\r" not in proc.stderr


def test_cli_help_lists_the_commands():
    proc = subprocess.run(
        [sys.executable, "-m", "planner", "--help"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0
    for command in ("generate", "simulate", "tune"):
        assert command in proc.stdout


def test_cli_reports_a_bad_config_without_a_traceback(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"version": "x", "remp": {"alpah": 1}}))
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "planner",
            "generate",
            "--out",
            str(tmp_path / "o.json"),
            "--config",
            str(bad),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 1
    assert "unknown field" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.parametrize(
    ("raw", "named"),
    [
        ({"taskplan": {"n_starts": "three"}}, "taskplan.n_starts: expected an integer"),
        ({"taskplan": {"n_starts": 2.5}}, "taskplan.n_starts: expected an integer"),
        ({"remp": {"alpha": "1"}}, "remp.alpha: expected a number"),
        ({"belief": {"gamma": None}}, "belief.gamma: expected a number"),
        ({"workers": True}, "workers: expected an integer"),
        ({"robots": "AB"}, "robots: expected a list of strings"),
        ({"taskplan": "greedy"}, "taskplan: expected an object"),
        ({"ground_truth": {"resolution": {"A": "fine"}}}, "ground_truth.resolution"),
    ],
)
def test_a_config_field_of_the_wrong_type_is_refused_by_its_name(raw, named):
    with pytest.raises(PlannerError, match=re.escape(named)):
        from_dict({"version": "x", **raw})


def test_a_per_robot_override_of_the_wrong_type_is_refused_by_its_name():
    cfg = from_dict({"version": "x", "overrides": {"C": {"remp": {"max_iter": 2.5}}}})
    with pytest.raises(PlannerError, match=re.escape("remp.max_iter: expected an integer")):
        cfg.for_robot("C")


def test_the_shipped_configs_pass_the_type_checks():
    for path in sorted((ROOT / "planner" / "configs").glob("*.json")):
        assert load_config(path).version, path


def test_a_draws_percentile_counts_the_reference_below_it_and_ties_half():
    reference = [0.1, 0.2, 0.2, 0.3]
    assert percentile_of(0.05, reference) == 0.0
    assert percentile_of(0.2, reference) == 50.0
    assert percentile_of(0.25, reference) == 75.0
    assert percentile_of(0.9, reference) == 100.0
    with pytest.raises(PlannerError):
        percentile_of(0.5, [])


def _pool(ious: list[float]) -> list[dict]:
    return [
        {
            "seed": 100 + k,
            "demos": [],
            "iou_after": [],
            "simulated": {"iou": v, "iou_queries": v, "reward": 2 * v},
        }
        for k, v in enumerate(ious)
    ]


def test_a_pool_outside_the_reference_mean_gives_a_warning():
    config = from_dict(reduced_raw())
    rng = np.random.default_rng(0)
    at_t = rng.normal(0.5, 0.1, 100)
    reference = [
        {"iou_after": [v / 2, v], "simulated": {"iou": v, "iou_queries": v, "reward": 2 * v}}
        for v in at_t
    ]
    mean, se = float(at_t.mean()), float(at_t.std(ddof=1) / 10)
    robot = load_robot("B")

    fair, warnings = traversal_condition(
        "B", robot, config, _pool([mean - se, mean + se]), reference
    )
    assert warnings == []
    assert fair["pool"]["check"]["iou"]["within"] is True
    assert fair["reference"]["iou"]["mean"] == pytest.approx(mean)
    assert fair["simulated_iou_mean"][-1] == pytest.approx(mean)
    top = max(at_t)
    assert fair["draws"][1]["percentile"]["iou"] == pytest.approx(100 * np.mean(at_t < mean + se))

    high, warnings = traversal_condition("B", robot, config, _pool([top, mean]), reference)
    check = high["pool"]["check"]
    assert check["iou"]["within"] is False and check["iou"]["deviation_se"] > 2
    # the other measures are checked and recorded, but only the grid IoU warns
    assert check["reward"]["within"] is False
    assert high["draws"][0]["percentile"]["reward"] == pytest.approx(99.5)
    assert high["draws"][0]["percentile"]["iou"] == pytest.approx(99.5)
    (warning,) = warnings
    assert warning.startswith("robot B: the traversal pool's mean grid IoU at T = 4")
    assert "flatter" in warning


def test_generate_says_it_is_working_at_least_every_heartbeat():
    import io
    import time

    stream = io.StringIO()
    progress = Progress(3, stream=stream, heartbeat_s=0.2)
    with progress.working("C ground truth"):
        time.sleep(0.75)
        progress.doing = "planning: 2 tasks left"
        time.sleep(0.5)
    lines = stream.getvalue().splitlines()
    assert sum("... C ground truth" in line for line in lines) >= 2
    assert any("... planning: 2 tasks left" in line for line in lines)
    quiet = io.StringIO()
    with Progress(3, stream=quiet, enabled=False, heartbeat_s=0.1).working("x"):
        time.sleep(0.3)
    assert quiet.getvalue() == ""


@pytest.mark.parametrize("value", [0, -1, 2.5, "8", True, None])
def test_a_config_with_a_bad_traversal_draws_is_refused_naming_it(value):
    raw = reduced_raw()
    raw["traversal_draws"] = value
    with pytest.raises(PlannerError, match="traversal_draws"):
        from_dict(raw)


def test_the_default_config_asks_for_a_pool_of_at_least_5():
    assert load_config().traversal_draws == 8
    assert draw_seeds(load_config()) == [2022 + k for k in range(8)]
