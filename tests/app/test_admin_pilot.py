"""Pilot runs: simulated participants through the real participant API in mode debug, their
data apart from live data, the analysis defined on them; and the power estimate."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.services.analysis.analysis import MEASURES, analyse
from app.services.analysis.pilot import run_http_pilot
from app.services.analysis.power import REQUEST_BUDGET, estimate_power, runs_that_fit
from app.services.analysis.simulated import simulate_observations
from planner.stimuli import Bundle
from tests.support.bundle import synthetic_bundle, write_synthetic_bundle
from tests.support.participant import client_for, prepared_settings


def test_a_pilot_on_a_production_server_needs_its_signed_link(
    database_url: str, tmp_path: Path
) -> None:
    from app.services.participant.debug_links import make_debug_token

    bundle = write_synthetic_bundle(tmp_path / "stimuli.json")
    settings = prepared_settings(database_url, tmp_path, bundle, env="production")
    with client_for(settings) as client:
        refused = run_http_pilot("", 2, seed=1, client=client)
        assert refused["completed"] == 0 and "mode_not_allowed" in refused["errors"][0]
        link = make_debug_token(settings.secret_key, 1)
        result = run_http_pilot("", 2, seed=1, client=client, debug_link=link)
        assert result["completed"] == 2, result["errors"]


def test_http_pilot_fills_debug_mode_only(database_url: str, tmp_path: Path) -> None:
    bundle = write_synthetic_bundle(tmp_path / "stimuli.json")
    settings = prepared_settings(database_url, tmp_path, bundle)
    auth = {"Authorization": f"Bearer {settings.admin_token}"}
    with client_for(settings) as client:
        result = run_http_pilot("", 9, seed=3, client=client)
        assert result["n_errors"] == 0, result["errors"]
        assert result["completed"] == 9
        live = client.get("/api/admin/analysis", headers=auth).json()
        assert live["n_participants"] == 0
        pilot = client.get("/api/admin/analysis?mode=debug", headers=auth).json()
        json.dumps(pilot, allow_nan=False)
        assert pilot["n_participants"] == 9
        assert pilot["n_observations"] == 27
        assert pilot["demographics"]["age"]["n"] == 9
        for condition in ("belief", "static", "traversal"):
            assert pilot["by_condition"][condition]["iou"]["n"] == 9
        # With per-participant noise the pilot's statistics are defined.
        for measure in ("iou", "reachability", "predictability"):
            assert pilot["tests"][measure]["kruskal"]["H"] is not None, measure
        listed = client.get("/api/admin/participants?mode=debug", headers=auth).json()
        assert listed["total"] == 9
        assert all(p["status"] == "completed" for p in listed["items"])
        overview = client.get("/api/admin/overview", headers=auth).json()
        assert overview["n_participants"] == 0


def test_simulated_observations_use_ground_truth() -> None:
    bundle = Bundle.from_json(synthetic_bundle())
    rows, people = simulate_observations(bundle, 5, np.random.default_rng(1))
    assert len(rows) == 5 * 3 * 3 and len(people) == 15
    assert all(0.0 <= r["iou"] <= 1.0 for r in rows)
    assert {r["reward"] for r in rows} <= {2.0, 0.0, -2.0}
    assert all(1 <= r[item] <= 7 for r in rows for item in ("trust", "reachability"))
    result = analyse(rows, people)
    json.dumps(result, allow_nan=False)
    assert all(result["tests"][m]["kruskal"]["df"] == 2 for m in MEASURES)


def test_simulated_traversal_participants_see_the_pool_in_turn() -> None:
    # Noise off: a participant's estimate is the threshold of the belief after the demo set
    # shown, so traversal participants k and k + n_draws (one draw) score alike, and the
    # draws of the pool differ, not one draw standing for the condition.
    from app.services.analysis.simulated import PilotModel
    from tests.support.bundle import DRAWS

    bundle = Bundle.from_json(synthetic_bundle())
    model = PilotModel(gamma_sd=0.0, lapse=0.0, bias_sd=0.0, noise_sd=0.0)
    rows, _ = simulate_observations(
        bundle, 2 * DRAWS, np.random.default_rng(3), model, conditions=("traversal",)
    )
    iou: dict[str, list[float]] = {}
    for r in rows:  # participants in order, robots in order
        iou.setdefault(r["robot"], []).append(r["iou"])
    for robot, scores in iou.items():
        assert scores[:DRAWS] == scores[DRAWS:], robot
    assert any(len(set(scores[:DRAWS])) > 1 for scores in iou.values())


def test_power_is_a_share_of_runs() -> None:
    bundle = Bundle.from_json(synthetic_bundle())
    result = estimate_power(bundle, 6, runs=4, seed=2)
    assert result["runs"] == 4
    assert set(result["power"]) >= {"iou.kruskal", "iou.belief_vs_static", "correlation.iou_reward"}
    assert all(v in (0.0, 0.25, 0.5, 0.75, 1.0) for v in result["power"].values())
    with pytest.raises(ValueError):
        estimate_power(bundle, 0, runs=1)


@pytest.mark.parametrize("kind", ["mixture", "noisy_or"])
def test_fast_belief_equals_the_planner_model(kind: str) -> None:
    from app.services.analysis.simulated import (
        PilotModel,
        belief_at,
        belief_from_distances,
        draw_person,
    )
    from planner.belief import make_model, squared_distance_to_path

    rng = np.random.default_rng(4)
    model = PilotModel(belief=make_model(kind, gamma=200.0))
    person = draw_person(model, rng)
    points = rng.uniform(-0.2, 0.2, size=(40, 2))
    paths = [rng.uniform(-0.2, 0.2, size=(12, 2)) for _ in range(4)]
    width = 0.4
    expected = belief_at(model, person, points, paths, width)
    distances = [squared_distance_to_path(points, p) / width**2 for p in paths]
    assert belief_from_distances(model, person, distances) == pytest.approx(expected, rel=1e-12)
    # The person keeps the study's kind of model: a noisy-OR belief starts at 0, not b0.
    start = belief_at(model, person, points, [], width)
    assert np.all(start == (0.0 if kind == "noisy_or" else model.belief.prior))


def test_the_pilot_models_the_bundles_kind_of_belief() -> None:
    from app.services.analysis.simulated import model_from_bundle

    class Planned:
        def __init__(self, belief: dict[str, object]) -> None:
            self.belief = belief

        def hyperparameter(self, name: str) -> dict[str, object]:
            return self.belief if name == "belief" else {}

    noisy = model_from_bundle(Planned({"kind": "noisy_or", "gamma": 120.0}))  # type: ignore[arg-type]
    assert noisy.belief.KIND == "noisy_or" and noisy.belief.gamma == 120.0
    assert model_from_bundle(Planned({"gamma": 120.0})).belief.KIND == "mixture"  # type: ignore[arg-type]


def test_power_endpoint(database_url: str, tmp_path: Path) -> None:
    bundle = write_synthetic_bundle(tmp_path / "stimuli.json")
    settings = prepared_settings(database_url, tmp_path, bundle)
    auth = {"Authorization": f"Bearer {settings.admin_token}"}
    with client_for(settings) as client:
        assert client.get("/api/admin/power", headers=auth).status_code == 422
        out = client.get("/api/admin/power?n_per_condition=5&runs=2", headers=auth)
        assert out.status_code == 200
        assert out.json()["runs"] == 2
        # More runs than fit in a request: a 422 naming the parameter and the command.
        fit = runs_that_fit(2000)
        refused = client.get(f"/api/admin/power?n_per_condition=2000&runs={fit + 1}", headers=auth)
        assert refused.status_code == 422
        [error] = refused.json()["detail"]
        assert error["loc"] == ["query", "runs"] and "python -m app power" in error["msg"]
        # Without runs: 20, or as many as fit.
        default = client.get("/api/admin/power?n_per_condition=5", headers=auth).json()
        assert default["runs"] == min(20, runs_that_fit(5))
        # A target above what a request may simulate is refused, naming the parameter.
        body = {"open": True, "target_per_condition": 100_000}
        assert client.post("/api/admin/recruitment", json=body, headers=auth).status_code == 200
        too_big = client.get("/api/admin/power", headers=auth)
        assert too_big.status_code == 422
        assert too_big.json()["detail"][0]["loc"] == ["query", "n_per_condition"]


def test_runs_that_fit_bound_the_work_of_a_request() -> None:
    assert runs_that_fit(5) == 38  # 6000 // 155
    assert runs_that_fit(2000) == 2
    assert all(runs_that_fit(n) * (n + 150) <= REQUEST_BUDGET for n in range(2, 2001))
    assert runs_that_fit(10**6) == 1  # always at least one run


def test_pilot_model_follows_the_bundle() -> None:
    from app.services.analysis.simulated import PilotModel, model_from_bundle

    data = synthetic_bundle()
    assert model_from_bundle(Bundle.from_json(data)) == PilotModel()
    data["hyperparameters"] = {
        "belief": {"gamma": 120.0, "d0": 0.02, "weight": 0.8, "prior": 0.5},
        "human": {"temperature": 0.25},
    }
    model = model_from_bundle(Bundle.from_json(data))
    assert (model.belief.gamma, model.belief.weight, model.temperature) == (120.0, 0.8, 0.25)


def test_the_pilot_route_and_form_choose_how_estimates_are_read(
    world: dict[str, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    """``POST /api/admin/pilot`` and the dashboard's form take ``response`` (threshold by
    default, or bernoulli) and the run's simulated participants read their belief so."""
    from fastapi.testclient import TestClient

    from app.main import create_app
    from app.services.analysis import pilot
    from tests.app.admin_factory import AUTH, STRONG

    started: list[Any] = []
    monkeypatch.setattr(
        pilot.RUNS, "start", lambda *args, **kwargs: started.append(args[4]) or True
    )
    with TestClient(create_app(world["settings"])) as client:
        assert client.post("/api/admin/pilot", json={"n": 2}, headers=AUTH).status_code == 202
        chosen = {"n": 2, "response": "bernoulli"}
        assert client.post("/api/admin/pilot", json=chosen, headers=AUTH).status_code == 202
        bad = client.post("/api/admin/pilot", json={"response": "coin"}, headers=AUTH)
        assert bad.status_code == 422 and bad.json()["detail"][0]["loc"][-1] == "response"
        page = client.get("/admin/login")
        token = page.text.split('name="csrf" value="')[1].split('"')[0]
        client.post(
            "/admin/login",
            data={"password": STRONG["admin_password"], "csrf": token, "next": "/admin"},
        )
        overview = client.get("/admin").text
        assert 'name="response"' in overview
        csrf = overview.split('name="csrf" value="')[1].split('"')[0]
        form = {"csrf": csrf, "n": "3", "response": "bernoulli"}
        assert client.post("/admin/pilot", data=form, follow_redirects=False).status_code == 303
    assert [model.response for model in started] == ["threshold", "bernoulli", "bernoulli"]
