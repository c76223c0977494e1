"""The stimulus bundle's typed contract: the JSON round-trips, and a bad bundle is refused
naming where."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import pytest

from planner.metrics import iou, iou_from_counts, iou_of_indices
from planner.stimuli import CONDITIONS, SCHEMA, Bundle, BundleError
from tests.support.bundle import synthetic_bundle


def test_the_synthetic_bundle_round_trips() -> None:
    data = synthetic_bundle()
    bundle = Bundle.from_json(data)
    assert bundle.to_json() == data
    assert set(bundle.robots) == {"A", "B", "C"}
    robot = bundle.robots["A"]
    assert tuple(robot.conditions) == CONDITIONS
    assert robot.reachable_queries == {
        p["index"] for p in data["robots"]["A"]["query_points"] if p["reachable"]
    }
    assert "reachable" not in json.dumps(robot.geometry())
    assert all("reachable" not in p.public() for p in robot.query_points)


def test_the_planners_bundle_round_trips(stimulus_bundle: Path) -> None:
    data = json.loads(stimulus_bundle.read_text())
    bundle = Bundle.from_json(data)
    assert bundle.schema == SCHEMA
    assert bundle.to_json() == data
    bundle.verify()


def _broken(change: Any) -> dict[str, Any]:
    data = copy.deepcopy(synthetic_bundle())
    change(data)
    return data


@pytest.mark.parametrize(
    ("change", "where"),
    [
        (lambda b: b.update(schema="calib.stimuli/0"), "schema"),
        (lambda b: b.update(demos_per_robot=0), "demos_per_robot"),
        (lambda b: b["robots"]["B"]["conditions"]["static"]["demos"].pop(), "robot B, condition"),
        (
            lambda b: b["robots"]["A"]["conditions"]["belief"]["demos"][1].update(fps=0),
            "robot A, condition belief, demo 1",
        ),
        (
            lambda b: b["robots"]["C"]["conditions"]["traversal"]["demos"][0].update(
                duration_s=99.0
            ),
            "robot C, condition traversal, demo 0",
        ),
        (lambda b: b["robots"]["A"]["objects"][1].update(id="o1"), "robot A"),
        (lambda b: b["robots"]["A"]["query_points"][0].update(index=5), "robot A"),
        (lambda b: b["robots"]["B"]["workspace"].update(x=[1.0, -1.0]), "robot B, workspace"),
        (lambda b: b["robots"]["B"]["query_points"][0].update(x=float("nan")), "robot B"),
    ],
)
def test_a_bad_bundle_is_refused_naming_where(change: Any, where: str) -> None:
    with pytest.raises(BundleError, match=f"stimulus bundle, {where}"):
        Bundle.from_json(_broken(change))


def test_iou_is_one_formula_in_every_form() -> None:
    selected, reachable = [1, 2, 3, 7], [2, 3, 4]
    masks = [[i in selected for i in range(9)], [i in reachable for i in range(9)]]
    expected = 2 / 5
    assert iou_of_indices(selected, reachable) == pytest.approx(expected)
    assert iou(*masks) == pytest.approx(expected)  # type: ignore[arg-type]
    assert iou_from_counts(2, 4, 3) == pytest.approx(expected)
    assert iou_of_indices([], reachable) == 0.0
    assert iou_of_indices(reachable, reachable) == 1.0
    with pytest.raises(ValueError, match="impossible"):
        iou_from_counts(4, 3, 3)
