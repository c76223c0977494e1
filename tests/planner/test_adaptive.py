"""Adaptive calibration in silico (planner.adaptive, ``simulate adaptive``): the probes, the
fit moving toward the simulated person's truth, the adaptive planner reproducing belief
when it is given the planner's own model, and the command line end to end, with real REMP
solves on a reduced real configuration."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from helpers import small_config

from planner import PlannerError, humanfit
from planner import belief as bm
from planner.adaptive import (
    AdaptiveSpec,
    cases,
    fit_probes,
    greedy_step,
    probe,
    run_sequence,
    simulate_adaptive,
)
from planner.simulation import _context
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
    with pytest.raises(PlannerError, match="fit"):
        AdaptiveSpec(fit=("lapse",))
    with pytest.raises(PlannerError, match="lapse"):
        AdaptiveSpec(lapse=0.0)


def test_probe_draws_from_the_true_belief_with_the_lapse() -> None:
    model = bm.BeliefModel()
    points = np.array([[0.0, 0.0], [0.5, 0.0], [5.0, 5.0]])  # on, near, far from the path
    path = np.array([[0.0, 0.0], [0.0, 0.1]])
    b = bm.belief_after(model, points, [path], 1.0)
    rng = np.random.default_rng(0)
    draws = np.array([probe(rng, model, [path], points, 1.0, 0.2) for _ in range(20000)])
    np.testing.assert_allclose(draws.mean(axis=0), 0.8 * b + 0.1, atol=0.012)


@pytest.fixture(scope="module")
def belief_plan() -> tuple:
    """Belief's greedy plan for robot A on the reduced config (T = 3)."""
    cfg = small_config().for_robot("A")
    planner, scene = _context("A", cfg)
    demos = select(planner, 3, "belief", cfg.taskplan)
    return cfg, [d.pair for d in demos], [d.path for d in demos], scene


@pytest.mark.slow
def test_the_planners_own_model_reproduces_belief(belief_plan: tuple) -> None:
    """greedy_step is greedy's step: told the planner's model (the oracle of the control
    case), the adaptive sequence is belief's plan, pair for pair and path for path."""
    cfg, pairs, paths, scene = belief_plan
    planner, _ = _context("A", cfg)
    out = run_sequence(
        planner, (pairs[0], paths[0]), 3, cfg.belief, scene.query_points, AdaptiveSpec(), None
    )
    assert out["pairs"] == pairs
    for a, b in zip(out["paths"], paths, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-9)
    assert planner.model == cfg.belief  # restored
    # and one step by hand
    planner.begin()
    step = greedy_step(planner, paths[:1], {pairs[0]})
    assert step.pair == pairs[1]


@pytest.mark.parametrize(("case", "below"), [("gamma/2", True), ("2gamma", False)])
def test_the_fit_moves_toward_the_persons_gamma(belief_plan: tuple, case: str, below: bool) -> None:
    """Probes of a person with gamma / 2 (2 gamma) after belief's demos: the fitted gamma
    ends below (above) the planner's 300 for most people, and closer to the truth after
    three probes than the planner's value is."""
    cfg, _, paths, scene = belief_plan
    human = cases(cfg.belief, [case])[case]
    spec = AdaptiveSpec(fit=("gamma",))
    last = []
    for seed in range(12):
        rng = np.random.default_rng(seed)
        blocks = []
        for t in range(1, len(paths) + 1):
            marks = probe(rng, human, paths[:t], scene.query_points, scene.scale, spec.lapse)
            blocks.append(humanfit.observe(paths[:t], scene.query_points, scene.scale, marks))
        last.append(fit_probes(blocks, cfg.belief, spec).values()["gamma"])
    last_arr = np.array(last)
    side = last_arr < cfg.belief.gamma if below else last_arr > cfg.belief.gamma
    assert side.sum() >= 10, (case, last)
    median_error = abs(np.log(np.median(last_arr) / human.gamma))
    assert median_error < abs(np.log(cfg.belief.gamma / human.gamma)), (case, last)


@pytest.mark.slow
def test_adaptive_fits_move_toward_the_truth_and_control_matches_belief() -> None:
    """simulate_adaptive on A: in the gamma / 2 case the fitted gamma is below the planner's
    after the last probe for most people; in the control case adaptive's IoU and reward at
    T are about belief's (the fit only adds noise there), and the oracle is belief."""
    cfg = small_config()
    r = simulate_adaptive(
        cfg, robots=["A"], case_labels=["control", "gamma/2"], max_demos=3, n_seeds=4, workers=2
    )
    a = r["robots"]["A"]
    gammas = np.array(a["gamma/2"]["adaptive"]["fitted"]["gamma"]["per_seed"])  # (4, 2)
    assert np.sum(gammas[:, -1] < 300.0) >= 3, gammas
    assert np.median(gammas[:, -1]) < 300.0, gammas
    control = a["control"]
    assert control["oracle"]["iou"] == control["belief"]["iou"]
    assert control["adaptive"]["iou"][-1] >= control["belief"]["iou"][-1] - 0.1, control
    assert control["adaptive"]["reward"][-1] >= control["belief"]["reward"][-1] - 0.3, control
    assert control["adaptive"]["iou"][0] == control["belief"]["iou"][0]  # the same first demo
    lo, hi = control["difference"]["iou"]["ci95"][-1]
    assert lo <= control["difference"]["iou"]["mean"][-1] <= hi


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
