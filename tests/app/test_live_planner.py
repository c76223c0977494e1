"""The solver processes' job (app.services.adaptive.live_planner), run in this process with the
real planner: the search over candidates and its time limit, the same plans as the
simulation's, the distance cache and the compiled NLP."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.config import Settings
from app.services.adaptive import adaptive, live_planner
from planner import compiled
from planner.adaptive import AdaptiveSpec, Shown, cases, probe, run_sequence
from planner.belief import squared_distance_to_path
from planner.config import load_config
from planner.live import SIGMA_GAIN
from planner.stimuli import Demo
from tests.support.requirements import unavailable

LIVE_CONFIG = Path(__file__).resolve().parents[1] / "support" / "adaptive-config.json"


@pytest.fixture(scope="module")
def job() -> dict[str, Any]:
    config = load_config(LIVE_CONFIG).for_robot("A").to_dict()
    live, _ = live_planner.planner_for("A", config)
    planner = live.planner
    shown = planner.static_for((0, 0))
    points = planner.gt.points[::97]
    truth = planner.gt.flat[::97].astype(bool)
    return {
        "robot": "A",
        "config": config,
        "paths": [shown.ee.tolist()],
        "shown": [(planner.starts[0].tolist(), planner.targets[0].tolist())],
        "points": points.tolist(),
        "probes": [{"seen": 1, "answers": truth.tolist()}],
        "settings": {"candidates": 3},
    }


def test_a_plan_solves_its_candidates_in_screening_order_until_its_search_time(
    job: dict[str, Any],
) -> None:
    now = time.time()
    full = live_planner.plan({**job, "deadline": now + 60.0, "search_until": now + 60.0})
    assert full["ok"], full.get("reason")
    assert full["plan"]["screened"] == 3 and full["plan"]["stopped"] is None
    assert len(full["plan"]["solved"]) == 3
    # the pre-planned trajectories compete at no solve: here the best-screened one
    assert [c["source"] for c in full["plan"]["pre_planned"]] == ["pre-planned trajectory"]
    assert full["plan"]["pre_planned"][0]["pair"] == full["plan"]["solved"][0]["pair"]
    sigmas = [c["sigma"] for c in full["plan"]["solved"] + full["plan"]["pre_planned"]]
    assert min(sigmas) <= full["plan"]["sigma"] <= min(sigmas) + SIGMA_GAIN

    # A plan that starts after its search time (it waited in the queue) keeps the best
    # candidate it has at no solve, and says so.
    now = time.time()
    late = live_planner.plan({**job, "deadline": now + 60.0, "search_until": now - 1.0})
    assert late["ok"], late.get("reason")
    assert late["plan"]["stopped"] == "search time" and late["plan"]["solved"] == []
    assert late["plan"]["chose_pre_planned"]
    assert late["plan"]["pair"] == full["plan"]["pre_planned"][0]["pair"]
    assert late["checks"]["passed"] and late["demo"]["frames"]

    # Without pre-planned candidates (static screening), it keeps the first it solves.
    static = {**job, "settings": {"candidates": 3, "preplanned": False}}
    now = time.time()
    first = live_planner.plan({**static, "deadline": now + 60.0, "search_until": now + 60.0})
    late = live_planner.plan({**static, "deadline": now + 60.0, "search_until": now - 1.0})
    assert late["ok"] and late["plan"]["stopped"] == "search time"
    assert [c["pair"] for c in late["plan"]["solved"]] == [first["plan"]["solved"][0]["pair"]]
    assert late["plan"]["pair"] == first["plan"]["solved"][0]["pair"]


def test_the_server_plans_what_the_simulation_plans(job: dict[str, Any]) -> None:
    """The deployed function, both ways: a simulated person of ``simulate adaptive``
    (planner.adaptive.run_sequence) over the server's own warm planner, and the same
    person's probes sent as the server sends them (app.services.adaptive.adaptive.job_for, with the
    server's live settings, through the solver process's ``plan``): the same plans."""
    live, cfg = live_planner.planner_for("A", job["config"])
    belief = []
    for t, pair in enumerate(live.table_pairs):
        demo = live.table[t][pair]
        belief.append(Shown(pair, demo.path, demo.start_q, demo.target, demo.result.q))
    human = cases(cfg.belief, ["gamma/2"])["gamma/2"]
    points = np.asarray(job["points"])
    settings = adaptive.live_settings(Settings())
    spec = AdaptiveSpec(live=settings)
    out = run_sequence(live, belief, 4, human, points, spec, np.random.default_rng(0))
    assert out["fallbacks"] == []

    rng = np.random.default_rng(0)
    shown: list[Demo] = [as_demo(belief[0])]
    probes: dict[int, set[int]] = {}
    for t in range(1, 4):
        marks = probe(
            rng,
            human,
            [np.asarray(d.ee) for d in shown],
            points,
            live.planner.robot.workspace_scale,
            spec.lapse,
        )
        probes[t] = {int(i) for i in np.flatnonzero(marks)}
        now = time.time()
        sent = adaptive.job_for(
            "A",
            job["config"],
            shown=shown,
            probes=probes,
            points=job["points"],
            planned=as_demo(belief[t]),
            settings=settings,
            deadline=now + 60.0,
            search_until=now + 60.0,
        )
        got = live_planner.plan(sent)
        assert got["ok"], got.get("reason")
        assert got["plan"]["pair"] == list(out["pairs"][t])
        np.testing.assert_allclose(got["demo"]["ee"], out["paths"][t], atol=1e-6)
        shown.append(Demo.from_json(got["demo"], f"demo {t}"))


def as_demo(shown: Shown) -> Demo:
    """A simulated demonstration as the bundle stores one (frames are not planned with)."""
    return Demo(
        start_q=shown.start_q.tolist(),
        target=shown.target.tolist(),
        q=shown.q.tolist(),
        ee=shown.path.tolist(),
        frames=[],
        fps=30.0,
        duration_s=0.0,
        solver={},
        simulated_iou_after=None,
    )


def test_a_plan_past_its_deadline_is_dropped_without_solving(job: dict[str, Any]) -> None:
    out = live_planner.plan({**job, "deadline": time.time() - 1.0})
    assert not out["ok"] and "queued past" in out["reason"]


def test_cached_path_distances_are_the_computed_ones_and_the_cache_is_bounded(
    job: dict[str, Any],
) -> None:
    live, _ = live_planner.planner_for("A", job["config"])
    planner = live.planner
    rng = np.random.default_rng(5)
    scale = planner.robot.workspace_scale
    paths = [rng.uniform(-1, 1, size=(8, 2)) * scale for _ in range(live.path_cache + 3)]
    for path in paths:
        got = live.distances(path)
        again = live.distances(path.copy())
        assert again is got  # the second look-up is the cache's
        expected = squared_distance_to_path(planner.gt.points, path) / scale**2
        np.testing.assert_array_equal(got, expected)
        assert not got.flags.writeable  # no plan can change a cached entry
    assert len(live._path_d) <= live.path_cache


def test_a_solver_process_compiles_its_planners_nlp_and_plans_the_same_after(
    job: dict[str, Any],
) -> None:
    """What a solver process's background thread does (CALIB_ADAPTIVE_COMPILE): compile each
    warm planner's NLP and use it. The plan after is the plan before, to the bit, and its
    record says which NLPs ran compiled."""
    if compiled.compiler() is None:
        unavailable("no C compiler (cc): scripts/test-deps.sh installs gcc")
    planner = live_planner.planner_for("A", job["config"])[0].planner
    planner.remp.unload_compiled()
    now = time.time()
    before = live_planner.plan({**job, "deadline": now + 60.0, "search_until": now + 60.0})
    assert before["ok"] and before["plan"]["compiled"] == []

    live_planner._compile_all()
    assert planner.remp.compiled == ("base",)
    now = time.time()
    after = live_planner.plan({**job, "deadline": now + 60.0, "search_until": now + 60.0})
    assert after["ok"] and after["plan"]["compiled"] == ["base"]
    assert after["plan"]["pair"] == before["plan"]["pair"]
    assert [c["sigma"] for c in after["plan"]["solved"]] == [
        c["sigma"] for c in before["plan"]["solved"]
    ]
    assert after["demo"]["q"] == before["demo"]["q"]
    assert after["demo"]["frames"] == before["demo"]["frames"]
