"""The stimulus bundle and ``python -m planner generate`` (a reduced but real config)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import assert_valid_trajectory

from planner import belief as bm
from planner.bundle import content_hash, generate_bundle
from planner.config import from_dict, load_config
from planner.robot import load_robot

ROOT = Path(__file__).resolve().parents[2]
TOP_KEYS = {
    "schema",
    "config_hash",
    "content_hash",
    "planner_version",
    "hyperparameters",
    "demos_per_robot",
    "robots",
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
    return raw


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
    assert bundle["schema"] == "calib.stimuli/1"
    assert bundle["demos_per_robot"] == 4
    assert set(bundle["robots"]) == {"A", "B", "C"}
    for name, robot in bundle["robots"].items():
        # the PR2's stimuli carry its body, for the drawing
        assert set(robot) == ROBOT_KEYS | ({"body"} if robot["kind"] == "pr2" else set())
        assert set(robot["conditions"]) == {"belief", "static", "traversal"}
        trav = robot["conditions"]["traversal"]
        assert set(trav) == {"seed", "simulated_iou_mean", "simulated_iou_se", "demos"}
        assert trav["seed"] == config.traversal.seed
        assert len(trav["simulated_iou_mean"]) == len(trav["simulated_iou_se"]) == 4
        assert set(robot["conditions"]["belief"]) == {"demos"}
        grid = robot["grid"]
        assert np.array(grid["reachable"]).shape == (len(grid["x"]), len(grid["y"]))
        assert len(robot["query_points"]) == (25 if name == "C" else 36)
        assert sum(o["reachable"] for o in robot["objects"]) == 2
        for cond in robot["conditions"].values():
            assert len(cond["demos"]) == 4
            for demo in cond["demos"]:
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
        for cond in entry["conditions"].values():
            for demo in cond["demos"]:
                q = np.array(demo["q"])
                np.testing.assert_allclose(q[0], demo["start_q"], atol=1e-6)
                assert_valid_trajectory(robot, q, np.array(demo["target"]), np.array(demo["ee"]))
                frames = np.array(demo["frames"])
                np.testing.assert_allclose(frames[-1, -1], demo["ee"][-1], atol=2e-6)
                np.testing.assert_allclose(frames[0, -1], demo["ee"][0], atol=2e-6)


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
