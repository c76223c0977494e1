"""Adaptive calibration in silico (planner.adaptive, ``simulate adaptive``) over the deployed
live planner (planner.live): the probes answered as the estimate is, the fit moving toward
the simulated person's truth, the fallback, and the command line end to end, with real
REMP solves on a reduced real configuration."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from helpers import small_config

from planner import PlannerError
from planner import belief as bm
from planner.adaptive import (
    AdaptiveSpec,
    Shown,
    _live,
    cases,
    probe,
    run_sequence,
    simulate_adaptive,
)
from planner.live import LiveRequest, LiveSettings, PrePlanned, ProbeAnswers
from planner.taskplan import select


def test_cases_and_spec() -> None:
    base = bm.BeliefModel()
    c = cases(base, ["control", "gamma/2", "2gamma", "weight=0.9", "d0=0.02"])
    assert c["control"] == base
    assert c["gamma/2"].gamma == 150.0 and c["2gamma"].gamma == 600.0
    assert c["weight=0.9"].weight == 0.9 and c["weight=0.9"].gamma == base.gamma
    assert c["d0=0.02"].d0 == 0.02
    with pytest.raises(PlannerError, match="unknown case"):
        cases(base, ["nope"])
    with pytest.raises(PlannerError, match="case"):
        cases(base, ["weight=2"])
    with pytest.raises(PlannerError, match="lapse"):
        AdaptiveSpec(lapse=0.5)
    assert AdaptiveSpec().live == LiveSettings()  # the deployed planner's own settings


def test_probes_are_the_estimate_with_lapses() -> None:
    """A probe is marked as the estimate is: {b > 0.5} of the person's belief, each answer
    flipped with the lapse rate (not drawn from b itself)."""
    model = bm.BeliefModel()
    points = np.array([[0.0, 0.0], [0.05, 0.0], [0.2, 0.0], [5.0, 5.0]])  # on, near, far
    path = np.array([[0.0, 0.0], [0.0, 0.1]])
    b = bm.belief_after(model, points, [path], 1.0)
    assert b[0] > 0.9 and 0.5 < b[1] < 0.9 and b[2] < 0.5
    rng = np.random.default_rng(0)
    draws = np.array([probe(rng, model, [path], points, 1.0, 0.2) for _ in range(20000)])
    expected = np.where(b > 0.5, 0.8, 0.2)
    np.testing.assert_allclose(draws.mean(axis=0), expected, atol=0.012)
    no_lapse = probe(np.random.default_rng(1), model, [path], points, 1.0, 0.0)
    np.testing.assert_array_equal(no_lapse, bm.estimate(b))


@pytest.fixture(scope="module")
def belief_plan() -> tuple:
    """Belief's greedy plan for robot A on the reduced config (T = 3) and A's live planner."""
    cfg = small_config().for_robot("A")
    live, scene = _live("A", cfg, ())
    demos = select(live.planner, 3, "belief", cfg.taskplan)
    shown = [Shown(d.pair, d.path, d.start_q, d.target, d.result.q) for d in demos]  # type: ignore[arg-type]
    return cfg, live, shown, scene


@pytest.mark.slow
def test_a_sequence_is_the_live_planners_plans_and_falls_back_to_belief(
    belief_plan: tuple,
) -> None:
    """Each adaptive demonstration is the live planner's plan from the person's probes so
    far (the same call the server's solver processes make); where a plan fails, the
    person sees belief's demonstration t, as the server's fallback serves it."""
    cfg, live, belief, scene = belief_plan
    human = cases(cfg.belief, ["gamma/2"])["gamma/2"]
    spec = AdaptiveSpec()
    out = run_sequence(live, belief, 3, human, scene.query_points, spec, np.random.default_rng(3))
    assert out["pairs"][0] == belief[0].pair and out["fallbacks"] == []
    # the same plans again, by hand, from the same probes
    rng = np.random.default_rng(3)
    shown, probes = [belief[0]], []
    for t in (1, 2):
        paths = [d.path for d in shown]
        marks = probe(rng, human, paths, scene.query_points, scene.scale, spec.lapse)
        probes.append(ProbeAnswers(t, marks))
        fallback = belief[t]
        planned = PrePlanned(fallback.path, fallback.q, fallback.start_q, fallback.target)
        shown_at = [(d.start_q, d.target) for d in shown]
        plan = live.plan(
            LiveRequest(paths, shown_at, scene.query_points, probes, planned), spec.live
        )
        assert plan.ok and plan.demo is not None
        assert plan.demo.pair == out["pairs"][t]
        np.testing.assert_array_equal(plan.demo.path, out["paths"][t])
        shown.append(
            Shown(
                plan.demo.pair,
                plan.demo.path,
                plan.demo.start_q,
                plan.demo.target,
                plan.demo.result.q,
            )
        )
    assert len(out["fits"]) == 2 and set(out["fits"][0]) == set(spec.live.fit)

    # A plan that finds no candidate fails, and the person is shown belief's demo t.
    nothing = AdaptiveSpec(live=LiveSettings(candidates=1, preplanned=False))
    original = live.static_d
    try:
        live.static_d = {}
        fell = run_sequence(live, belief, 3, human, scene.query_points, nothing, None)
    finally:
        live.static_d = original
    assert [t for t, _ in fell["fallbacks"]] == [1, 2]
    assert fell["pairs"] == [d.pair for d in belief]
    for got, want in zip(fell["paths"], belief, strict=True):
        np.testing.assert_array_equal(got, want.path)


@pytest.mark.slow
def test_simulate_adaptive_runs_the_live_planner_for_every_person() -> None:
    """simulate_adaptive on A: every person's first demonstration is belief's, each later
    one a live plan (one per probe, recorded with its pair), the fits recorded per probe,
    and the differences' intervals around their means."""
    cfg = small_config()
    r = simulate_adaptive(
        cfg, robots=["A"], case_labels=["control", "gamma/2"], max_demos=3, n_seeds=4, workers=2
    )
    assert r["meta"]["live"] == LiveSettings().to_dict()
    control = r["robots"]["A"]["control"]
    # told the planner's own model, the live planner plans belief's demonstrations
    assert control["oracle"]["pairs"] == control["belief"]["pairs"]
    assert control["oracle"]["iou_queries"] == control["belief"]["iou_queries"]
    assert control["oracle"]["reward"] == control["belief"]["reward"]
    for case in ("control", "gamma/2"):
        rec = r["robots"]["A"][case]
        assert rec["adaptive"]["iou_queries"][0] == rec["belief"]["iou_queries"][0]
        gammas = np.array(rec["adaptive"]["fitted"]["gamma"]["per_seed"])
        assert gammas.shape == (4, 2)
        for person in rec["adaptive"]["per_seed"]:
            assert person["pairs"][0] == rec["belief"]["pairs"][0]
            assert [p["pair"] for p in person["plans"]] == person["pairs"][1:]
        for key in ("iou_queries", "iou", "reward"):
            lo, hi = rec["difference"][key]["ci95"][-1]
            assert lo <= rec["difference"][key]["mean"][-1] <= hi


@pytest.mark.slow
def test_cli_runs_a_tiny_adaptive_case(tmp_path: Path) -> None:
    from planner.cli import main

    cfg_path = tmp_path / "config.json"
    cfg_path.write_text(json.dumps(small_config().to_dict()))
    out, md, fig = tmp_path / "adaptive.json", tmp_path / "adaptive.md", tmp_path / "fig"
    argv = [
        "simulate",
        "adaptive",
        "--robots",
        "A",
        "--cases",
        "control,gamma/2",
        "--max-demos",
        "2",
        "--seeds",
        "2",
        "--fit",
        "gamma",
        "--workers",
        "1",
        "--config",
        str(cfg_path),
        "--json",
        str(out),
        "--markdown",
        str(md),
        "--plot",
        str(fig),
        "--quiet",
    ]
    assert main(argv) == 0
    data = json.loads(out.read_text())
    assert data["meta"]["command"].startswith("python -m planner simulate adaptive --robots A")
    assert data["meta"]["fit"] == ["gamma"] and data["meta"]["n_seeds"] == 2
    for case in ("control", "gamma/2"):
        rec = data["robots"]["A"][case]
        assert set(rec) >= {"belief", "adaptive", "oracle", "difference", "human_belief"}
        assert len(rec["adaptive"]["iou"]) == 2 and rec["adaptive"]["n_seeds"] == 2
        assert len(rec["adaptive"]["fitted"]["gamma"]["per_seed"]) == 2
    assert data["robots"]["A"]["gamma/2"]["human_belief"]["gamma"] == 150.0
    assert "| A | gamma/2 |" in md.read_text()
    for name in ("iou", "reward", "iou_queries", "sigma", "fitted_gamma"):
        for ext in ("png", "svg"):
            assert (fig / f"adaptive_{name}.{ext}").stat().st_size > 1000
