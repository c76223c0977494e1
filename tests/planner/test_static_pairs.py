"""Static demonstrates belief's (start, target) pairs in belief's order; static_own."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from helpers import small_config

from planner import PlannerError
from planner.bundle import Task, build_planner, make_tasks, run_task
from planner.robot import load_robot
from planner.simulation import planned_paths, simulate
from planner.taskplan import greedy, on_pairs, plan_condition, remp_t


@pytest.fixture(scope="module")
def planner_a():
    return build_planner(load_robot("A"), small_config())


# -- static demonstrates belief's pairs ------------------------------------------------------
def test_static_uses_beliefs_pairs_in_beliefs_order_and_differs_only_in_trajectory(planner_a):
    p = planner_a
    params = small_config().taskplan
    belief = plan_condition(p, "belief", 3, params)
    static = plan_condition(p, "static", 3, params)
    assert [d.pair for d in static] == [d.pair for d in belief]
    for b, s in zip(belief, static, strict=True):
        np.testing.assert_array_equal(b.start_q, s.start_q)
        np.testing.assert_array_equal(b.target, s.target)
        # static's trajectory is the static-cost solution of the pair, whatever came before
        np.testing.assert_allclose(s.result.q, p.static_for(s.pair).q)
    # before any demonstration the belief cost is the static one; then they differ
    np.testing.assert_allclose(belief[0].result.q, static[0].result.q)
    for b, s in zip(belief[1:], static[1:], strict=True):
        assert np.abs(b.result.ee - s.result.ee).max() > 1e-3
    # static's own greedy selection is another thing: it is kept as static_own
    own = plan_condition(p, "static_own", 3, params)
    np.testing.assert_allclose(
        np.concatenate([d.path for d in own]),
        np.concatenate([d.path for d in greedy(p, 3, "static")]),
    )
    with pytest.raises(PlannerError, match="unknown method"):
        plan_condition(p, "nope", 1, params)


def test_on_pairs_keeps_earlier_failures_and_follows_the_given_order(planner_a):
    p = planner_a
    p.failures[:] = ["earlier"]
    pairs = [(1, 2), (0, 0)]
    demos = remp_t(p, pairs, "belief")
    p.failures[:] = ["earlier"]
    static = on_pairs(p, demos, "static")
    assert [d.pair for d in static] == pairs
    assert p.failures[0] == "earlier"


def test_bundle_task_plans_static_on_beliefs_pairs():
    cfg = small_config()
    tasks = make_tasks(replace(cfg, robots=("A",)))
    planned = [t for t in tasks if t.kind != "traversal"]
    assert planned == [Task("A", "belief", kinds=("belief", "static"))]
    out = run_task(planned[0], cfg.for_robot("A"))
    belief, static = out["plans"]["belief"]["demos"], out["plans"]["static"]["demos"]
    assert len(belief) == len(static) == cfg.demos_per_robot
    for b, s in zip(belief, static, strict=True):
        np.testing.assert_array_equal(b["start_q"], s["start_q"])
        np.testing.assert_array_equal(b["target"], s["target"])
    assert any(np.abs(b["ee"] - s["ee"]).max() > 1e-3 for b, s in zip(belief, static, strict=True))
    # a config whose only planned condition is static still plans belief's pairs first
    only = replace(cfg, robots=("A",), conditions=("static", "traversal"))
    (task,) = [t for t in make_tasks(only) if t.kind != "traversal"]
    assert task.kinds == ("static",)
    alone = run_task(task, only.for_robot("A"))
    assert set(alone["plans"]) == {"static"}
    for a, s in zip(alone["plans"]["static"]["demos"], static, strict=True):
        np.testing.assert_allclose(a["q"], s["q"])


def test_simulation_static_follows_belief_and_static_own_still_runs(planner_a):
    cfg = small_config()
    plans = planned_paths(planner_a, ("belief", "static"), 3, cfg)
    belief = plan_condition(planner_a, "belief", 3, cfg.taskplan)
    expected = [d.path for d in on_pairs(planner_a, belief, "static")]
    for t in range(3):
        assert len(plans["static"][t]) == t + 1
        for got, want in zip(plans["static"][t], expected, strict=False):
            np.testing.assert_allclose(got, want)
    out = simulate(
        cfg, robots=["A"], methods=["belief", "static", "static_own"], max_demos=2, workers=1
    )
    a = out["robots"]["A"]
    assert set(a) == {"belief", "static", "static_own"}
    for method in a:
        assert all(len(v) == 2 for v in a[method].values())
    assert a["belief"]["iou"][0] == a["static"]["iou"][0] == a["static_own"]["iou"][0]
