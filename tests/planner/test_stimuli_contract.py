"""The stimulus bundle's typed contract: the JSON round-trips, and a bad bundle is refused
naming where."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import pytest

from planner.metrics import iou, iou_from_counts, iou_of_indices
from planner.stimuli import CONDITIONS, LEGACY_SCHEMA, MEASURES, SCHEMA, Bundle, BundleError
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


def test_the_bundle_holds_a_pool_of_at_least_5_traversal_draws(stimulus_bundle: Path) -> None:
    """Section 10: every robot's traversal is a pool of at least 5 draws of distinct seeds,
    each with valid demos, and every demo set a participant can see has its figures."""
    bundle = Bundle.from_json(json.loads(stimulus_bundle.read_text()))
    assert bundle.warnings is not None
    for name, robot in bundle.robots.items():
        draws = robot.draws()
        assert len(draws) >= 5, name
        assert len({d.seed for d in draws}) == len(draws)
        for k, draw in enumerate(draws):
            assert len(draw.demos) == bundle.demos_per_robot
            assert robot.demos("traversal", k) == draw.demos
            assert draw.simulated is not None and draw.percentile is not None
            assert all(0.0 <= draw.percentile[m] <= 100.0 for m in MEASURES)
        assert robot.demos("traversal") == draws[0].demos
        for condition in ("belief", "static"):
            simulated = robot.conditions[condition].simulated
            assert simulated is not None and 0.0 <= simulated.iou <= 1.0
        statistics = robot.conditions["traversal"].statistics
        assert {"seed", "reference", "pool", "simulated_iou_mean"} <= set(statistics)
        with pytest.raises(IndexError, match="draws 0"):
            robot.demos("traversal", len(draws))


def _legacy(data: dict[str, Any]) -> dict[str, Any]:
    """The bundle as schema 1 wrote it: one traversal draw, its demos in the condition."""
    old = copy.deepcopy(data)
    old["schema"] = LEGACY_SCHEMA
    del old["warnings"]
    for robot in old["robots"].values():
        for name, condition in robot["conditions"].items():
            condition.pop("simulated", None)
            if name == "traversal":
                first = condition.pop("draws")[0]
                for key in ("reference", "pool"):
                    del condition[key]
                condition.update(seed=first["seed"], demos=first["demos"])
    return old


def test_a_schema_1_bundle_is_still_read_as_a_pool_of_its_one_draw() -> None:
    old = _legacy(synthetic_bundle())
    bundle = Bundle.from_json(old)
    assert bundle.schema == LEGACY_SCHEMA and bundle.warnings is None
    assert bundle.to_json() == old  # stored sets keep the JSON they were stored with
    robot = bundle.robots["B"]
    (draw,) = robot.draws()
    assert draw.seed == 7 and draw.simulated is None
    assert robot.demos("traversal", 0) == robot.demos("traversal") == draw.demos
    assert robot.conditions["belief"].simulated is None


def test_a_bundle_of_an_unknown_schema_is_refused_naming_the_ones_read() -> None:
    with pytest.raises(BundleError, match="calib.stimuli/2.*calib.stimuli/1"):
        Bundle.from_json(_broken(lambda b: b.update(schema="calib.stimuli/3")))


def _set(path: list[Any], value: Any) -> Any:
    def change(b: dict[str, Any]) -> None:
        node = b
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value

    return change


TRAVERSAL = ["robots", "A", "conditions", "traversal"]
DRAW_1 = [*TRAVERSAL, "draws", 1]


@pytest.mark.parametrize(
    ("change", "where"),
    [
        (_set([*TRAVERSAL, "draws"], []), "robot A, condition traversal: expected a list of"),
        (_set([*DRAW_1, "seed"], 7), "robot A, condition traversal: the draws' seeds"),
        (_set([*DRAW_1, "seed"], "8"), "robot A, condition traversal, draw 1: seed"),
        (_set([*DRAW_1, "percentile", "iou"], 101.0), "robot A, condition traversal, draw 1, pe"),
        (_set([*DRAW_1, "simulated", "iou"], 1.5), "robot A, condition traversal, draw 1, sim"),
        (_set([*DRAW_1, "demos"], []), "robot A, condition traversal, draw 1: expected 4 demos"),
        (lambda b: b["robots"]["A"]["conditions"]["static"].pop("simulated"), "robot A, cond"),
        (lambda b: b.pop("warnings"), "warnings"),
    ],
)
def test_a_bad_pool_is_refused_naming_where(change: Any, where: str) -> None:
    with pytest.raises(BundleError, match=f"stimulus bundle, {where}"):
        Bundle.from_json(_broken(change))


def test_every_visible_demo_set_has_the_three_measures() -> None:
    bundle = Bundle.from_json(synthetic_bundle())
    for robot in bundle.robots.values():
        sets = [robot.conditions[c].simulated for c in ("belief", "static")]
        sets += [d.simulated for d in robot.draws()]
        for simulated in sets:
            assert simulated is not None
            assert set(simulated.to_json()) == set(MEASURES)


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
            lambda b: b["robots"]["C"]["conditions"]["traversal"]["draws"][2]["demos"][0].update(
                duration_s=99.0
            ),
            "robot C, condition traversal, draw 2, demo 0",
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
