"""The hyper-parameter grid search: grid, resumption, winner and the versioned config."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from planner import PlannerError
from planner import tune as tune_mod
from planner.config import from_dict, load_config
from planner.tune import (
    DEFAULT_GRID,
    apply_point,
    best_point,
    grid_points,
    load_done,
    point_key,
    tune,
    tuned_config,
)


def small_base():
    raw = load_config().to_dict()
    raw["taskplan"].update(n_starts=2, n_targets=4)
    raw["remp"].update(n_waypoints=10)
    raw["ground_truth"]["resolution"] = {"A": 0.01, "B": 0.01, "C": 0.05}
    return from_dict(raw)


def test_grid_points_in_a_fixed_order() -> None:
    pts = grid_points({"remp.alpha": [1, 2], "taskplan.a2": [0.1, 0.2, 0.3]})
    assert len(pts) == 6
    assert pts[0] == {"remp.alpha": 1, "taskplan.a2": 0.1}
    assert pts[1] == {"remp.alpha": 1, "taskplan.a2": 0.2}
    assert len(grid_points(DEFAULT_GRID)) == 32


def test_grid_stages_are_joined_without_repeats() -> None:
    stages = [{"remp.alpha": [1, 2]}, {"remp.alpha": [2, 3]}]
    assert grid_points(stages) == [{"remp.alpha": 1}, {"remp.alpha": 2}, {"remp.alpha": 3}]


def test_results_of_another_planner_are_not_reused() -> None:
    base = load_config()
    assert tune_mod.search_hash(base) != base.hash()
    assert len(tune_mod.planner_fingerprint()) == 64


def test_grid_keys_are_checked() -> None:
    with pytest.raises(PlannerError, match="remp.FIELD"):
        grid_points({"belief.gamma": [1.0]})  # the human model is not tuned
    with pytest.raises(PlannerError, match="no values"):
        grid_points({"remp.alpha": []})
    with pytest.raises(PlannerError, match="no such config field"):
        apply_point(load_config(), {"remp.nope": 1})


def test_apply_point_leaves_the_human_alone() -> None:
    base = load_config()
    cfg = apply_point(base, {"remp.alpha": 7.0, "taskplan.a1": 0.11})
    assert cfg.remp.alpha == 7.0 and cfg.taskplan.a1 == 0.11
    assert cfg.belief == base.belief and cfg.human == base.human


def test_best_point_prefers_the_first_of_ties() -> None:
    recs: list[dict[str, Any]] = [
        {"point": {"a": 1}, "objective": None},
        {"point": {"a": 2}, "objective": 0.5},
        {"point": {"a": 3}, "objective": 0.7},
        {"point": {"a": 4}, "objective": 0.7},
    ]
    assert best_point(recs)["point"] == {"a": 3}
    with pytest.raises(PlannerError):
        best_point([{"point": {}, "objective": None}])


def test_load_done_skips_torn_lines_and_other_bases(tmp_path: Path) -> None:
    path = tmp_path / "points.jsonl"
    good = {"key": "k1", "base_hash": "h", "objective": 0.1}
    other = {"key": "k2", "base_hash": "other", "objective": 0.2}
    path.write_text(json.dumps(good) + "\n" + json.dumps(other) + "\n" + '{"key": "k3", "ba')
    assert list(load_done(path, "h")) == ["k1"]


@pytest.mark.slow
def test_tune_is_resumable_and_writes_a_loadable_config(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    base = small_base()
    grid = {"remp.alpha": [0.5, 2.0], "remp.beta": [5.0], "remp.lam": [1.0]}
    lines: list[str] = []
    winner, records = tune(base, grid, tmp_path, ["A"], workers=2, progress=lines.append)
    assert len(records) == 2 and all(r["objective"] is not None for r in records)
    assert winner["objective"] == max(r["objective"] for r in records)
    assert any("ETA" in line for line in lines)
    assert len((tmp_path / "points.jsonl").read_text().splitlines()) == 2

    # a restart evaluates nothing again
    def boom(*_args: Any) -> Any:
        raise AssertionError("a finished point was evaluated again")

    monkeypatch.setattr(tune_mod, "evaluate_point", boom)
    winner2, records2 = tune(base, grid, tmp_path, ["A"], workers=1)
    assert winner2 == winner and records2 == records

    raw = tuned_config(base, winner, grid, "tuned-test", ["A"], len(records))
    out = tmp_path / "tuned.json"
    out.write_text(json.dumps(raw))
    cfg = load_config(out)
    assert cfg.version == "tuned-test"
    assert cfg.remp.alpha == winner["point"]["remp.alpha"]
    assert cfg.tuned_from["winner"] == winner["point"]
    assert cfg.belief == base.belief
    assert point_key(winner["point"]) == winner["key"]


def test_cli_dry_run(capsys: pytest.CaptureFixture[str]) -> None:
    from planner.cli import main

    assert main(["tune", "--dry-run"]) == 0
    assert json.loads(capsys.readouterr().out)["n_points"] == 32
