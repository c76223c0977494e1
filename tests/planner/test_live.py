"""The deployed live planner (planner.live), with real REMP solves on a reduced real
configuration: its settings, the pre-planned candidates (the planner's own greedy belief
plan), the fit of thresholded probes, the time limits and the fallback candidate."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from helpers import small_config

from planner import PlannerError
from planner import belief as bm
from planner.adaptive import Shown, _live, cases, probe
from planner.live import (
    PREPLANNED,
    SIGMA_GAIN,
    LiveRequest,
    LiveSettings,
    PrePlanned,
    ProbeAnswers,
)
from planner.taskplan import select


def test_settings_check_and_round_trip() -> None:
    with pytest.raises(PlannerError, match="fit"):
        LiveSettings(fit=("lapse",))
    with pytest.raises(PlannerError, match="lapse"):
        LiveSettings(lapse=0.0)
    with pytest.raises(PlannerError, match="candidates"):
        LiveSettings(candidates=-1)
    with pytest.raises(PlannerError, match="response"):
        LiveSettings(response="guess")
    with pytest.raises(PlannerError, match="prior_sd"):
        LiveSettings(prior_sd=0.0)
    settings = LiveSettings(candidates=5, fit=("gamma", "weight"), response="bernoulli")
    assert LiveSettings.from_dict(settings.to_dict()) == settings
    assert LiveSettings.from_dict({}) == LiveSettings()
    with pytest.raises(PlannerError, match="unknown"):
        LiveSettings.from_dict({"budget": 1.0})


@pytest.fixture(scope="module")
def world() -> tuple:
    """Robot A on the reduced config: its live planner (pre-planned over T = 4), belief's
    greedy plan as shown demonstrations, and the scene."""
    cfg = small_config().for_robot("A")
    live, scene = _live("A", cfg, ())
    demos = select(live.planner, cfg.demos_per_robot, "belief", cfg.taskplan)
    belief = [Shown(d.pair, d.path, d.start_q, d.target, d.result.q) for d in demos]  # type: ignore[arg-type]
    return cfg, live, belief, scene


def request(belief: list, t: int, scene: object, probes: list | None = None) -> LiveRequest:
    """The request for demonstration t after belief's first t, with belief's t as the
    pre-planned fallback."""
    shown, planned = belief[:t], belief[t]
    return LiveRequest(
        paths=[d.path for d in shown],
        shown=[(d.start_q, d.target) for d in shown],
        points=scene.query_points,  # type: ignore[attr-defined]
        probes=probes or [],
        planned=PrePlanned(planned.path, planned.q, planned.start_q, planned.target),
    )


def test_the_pre_planned_candidates_are_the_greedy_belief_plan(world: tuple) -> None:
    cfg, live, belief, _ = world
    assert live.table_pairs == [d.pair for d in belief]
    assert len(live.table) == cfg.demos_per_robot
    for step, shown in zip(live.table, belief, strict=True):
        np.testing.assert_array_equal(step[shown.pair].path, shown.path)
        assert set(step) <= set(live.planner.pairs)


@pytest.mark.slow
def test_told_the_planners_model_it_plans_beliefs_demonstrations(world: tuple) -> None:
    """The control case costs nothing: after belief's demonstrations and under the
    planner's own model, each plan is belief's next demonstration."""
    cfg, live, belief, scene = world
    for t in range(1, cfg.demos_per_robot):
        plan = live.plan(request(belief, t, scene), model=cfg.belief)
        assert plan.ok and plan.demo is not None, plan.reason
        assert plan.demo.pair == belief[t].pair
        np.testing.assert_array_equal(plan.demo.path, belief[t].path)
        assert plan.belief["fitted"] is False
        assert len(plan.plan["solved"]) == LiveSettings().candidates


def test_the_fit_reads_thresholded_probes(world: tuple) -> None:
    """No probes: the planner's model. After one demonstration a threshold reader's marks
    are {d < d0} whatever their gamma, so the fit stays at the planner's value; after
    three, a gamma / 2 (2 gamma) person's probes move it below (above) 300 for most."""
    cfg, live, belief, scene = world
    settings = LiveSettings()
    model, record = live.fit(request(belief, 1, scene), settings)
    assert model == cfg.belief and record["fitted"] is False
    paths = [d.path for d in belief[:3]]
    for case, below in (("gamma/2", True), ("2gamma", False)):
        human = cases(cfg.belief, [case])[case]
        first, last = [], []
        for seed in range(12):
            rng = np.random.default_rng(seed)
            probes = []
            for t in range(1, 4):
                marks = probe(rng, human, paths[:t], scene.query_points, scene.scale, 0.05)
                probes.append(ProbeAnswers(t, marks))
            model, record = live.fit(request(belief, 1, scene, probes[:1]), settings)
            first.append(model.gamma)
            model, record = live.fit(request(belief, 3, scene, probes), settings)
            assert record["fitted"] and record["n_answers"] == 3 * len(scene.query_points)
            assert record["response"] == "threshold" and record["method"] == "grid"
            last.append(model.gamma)
        assert np.mean(np.isclose(first, cfg.belief.gamma)) >= 10 / 12, (case, first)
        side = np.array(last) < 300.0 if below else np.array(last) > 300.0
        assert side.sum() >= 10, (case, last)


def test_the_bernoulli_response_fits_bernoulli_answers(world: tuple) -> None:
    """With ``response="bernoulli"`` the fit reads answers drawn from b itself (section 8's
    model): a hundred such probes of a gamma / 2 person after three demonstrations put the
    fitted gamma within 30 % of 150."""
    cfg, live, belief, scene = world
    human = dataclasses.replace(cfg.belief, gamma=150.0)
    paths = [d.path for d in belief[:3]]
    b = bm.belief_after(human, scene.query_points, paths, scene.scale)
    rng = np.random.default_rng(0)
    probes = [ProbeAnswers(3, rng.random(len(b)) < 0.95 * b + 0.025) for _ in range(100)]
    settings = LiveSettings(response="bernoulli")
    model, _ = live.fit(request(belief, 3, scene, probes), settings)
    assert abs(np.log(model.gamma / 150.0)) < np.log(1.3), model.gamma


@pytest.mark.slow
def test_a_plan_out_of_time_keeps_the_best_pre_planned_trajectory(world: tuple) -> None:
    cfg, live, belief, scene = world
    human = cases(cfg.belief, ["gamma/2"])["gamma/2"]
    late = live.plan(request(belief, 2, scene), model=human, deadline=0.0, clock=lambda: 1.0)
    assert late.ok and late.plan["stopped"] == "budget" and late.plan["solved"] == []
    assert late.plan["chose_pre_planned"] and late.demo is not None
    best = min(late.plan["pre_planned"], key=lambda c: c["sigma"])
    assert late.plan["pair"] == best["pair"] and late.plan["sigma"] == best["sigma"]
    queued = live.plan(request(belief, 2, scene), model=human, search_until=0.0, clock=lambda: 1.0)
    assert queued.ok and queued.plan["stopped"] == "search time" and queued.plan["solved"] == []
    full = live.plan(request(belief, 2, scene), model=human)
    assert full.plan["stopped"] is None
    sigmas = [c["sigma"] for c in full.plan["solved"] + full.plan["pre_planned"]]
    assert min(sigmas) <= full.plan["sigma"] <= min(sigmas) + SIGMA_GAIN


@pytest.mark.slow
def test_the_fallback_competes_and_a_shown_pair_never_comes_back(world: tuple) -> None:
    cfg, live, belief, scene = world
    req = request(belief, 1, scene)
    plan = live.plan(req, model=cfg.belief)
    sources = {c["source"]: c["pair"] for c in plan.plan["pre_planned"]}
    assert sources["fallback"] == list(belief[1].pair)
    # the fallback alone, and the winner: it is the planner's own choice here
    alone = live.plan(req, dataclasses.replace(LiveSettings(), candidates=0), model=cfg.belief)
    assert alone.plan["pair"] == list(belief[1].pair)
    table = live.table
    try:
        live.table = []  # no pre-planned trajectories: the fallback is the only free one
        fallback_only = live.plan(req, model=cfg.belief, deadline=0.0, clock=lambda: 1.0)
    finally:
        live.table = table
    assert fallback_only.ok and fallback_only.demo is not None
    assert fallback_only.demo.result.status == PREPLANNED
    np.testing.assert_array_equal(fallback_only.demo.path, belief[1].path)
    # a fallback whose pair was shown already is not a candidate
    repeat = LiveRequest(req.paths, req.shown, req.points, [], planned=req.planned)
    shown_twice = dataclasses.replace(
        repeat, shown=[(belief[1].start_q, belief[1].target)], paths=[belief[1].path]
    )
    plan = live.plan(shown_twice, model=cfg.belief)
    assert all(c["pair"] != list(belief[1].pair) for c in plan.plan["pre_planned"])
    assert plan.plan["pair"] != list(belief[1].pair)


@pytest.mark.slow
def test_without_pre_planned_candidates_the_static_trajectories_screen(world: tuple) -> None:
    cfg, live, belief, scene = world
    settings = dataclasses.replace(LiveSettings(), preplanned=False)
    plan = live.plan(request(belief, 2, scene), settings, model=cfg.belief)
    assert plan.ok and plan.plan["pre_planned"] == []
    assert len(plan.plan["solved"]) == settings.candidates
    assert not plan.plan["chose_pre_planned"]


def test_a_planner_weight_of_one_is_fitted_from_the_box_edge(world: tuple) -> None:
    """A weight of 1 (the paper's update) is outside the fit's box for the weight: the grid
    is anchored at the box's edge, and with nothing to tell values apart the fit keeps
    the planner's own model."""
    cfg, live, belief, scene = world
    own = live.planner.model
    try:
        live.planner.model = dataclasses.replace(own, weight=1.0)
        settings = LiveSettings(fit=("gamma", "weight"))
        marks = probe(
            np.random.default_rng(0),
            live.planner.model,
            [belief[0].path],
            scene.query_points,
            scene.scale,
            0.0,
        )
        model, record = live.fit(request(belief, 1, scene, [ProbeAnswers(1, marks)]), settings)
        assert record["fitted"] and model == live.planner.model
    finally:
        live.planner.model = own
