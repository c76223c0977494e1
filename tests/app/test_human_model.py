"""``GET /api/admin/human-model`` and ``python -m app fit-human``: the belief model fitted to
pilot participants who answer from a known model, through the real participant API."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy import stats

from app.services.pilot import run_http_pilot
from app.services.simulated import PilotModel
from planner import humanfit
from planner.belief import BeliefModel
from planner.config import load_config
from planner.stimuli import Bundle
from tests.support.participant import client_for, prepared_settings

TRUTH = {"gamma": 150.0, "weight": 0.7, "d0": 0.02, "lapse": 0.08}
KNOWN = PilotModel(
    belief=BeliefModel(gamma=TRUTH["gamma"], weight=TRUTH["weight"], d0=TRUTH["d0"]),
    gamma_sd=0.0,
    response="bernoulli",
    lapse=TRUTH["lapse"],
)
N_PILOT = 30


def auth_of(settings: Any) -> dict[str, str]:
    return {"Authorization": f"Bearer {settings.admin_token}"}


def blocks_from_exports(client: Any, auth: dict[str, str], bundle: Bundle) -> list[Any]:
    """The fit's data rebuilt from the researcher's exports, not from the service."""
    people = client.get(
        "/api/admin/export?table=participants&format=json&mode=debug", headers=auth
    ).json()
    rows = client.get(
        "/api/admin/export?table=estimates&format=json&mode=debug", headers=auth
    ).json()
    condition = {p["participant_id"]: p["condition"] for p in people if p["status"] == "completed"}
    answers: dict[tuple[str, str], dict[str, dict[int, bool]]] = {}
    for r in rows:
        if r["participant_id"] in condition:
            key = (r["robot"], condition[r["participant_id"]])
            answers.setdefault(key, {}).setdefault(r["participant_id"], {})[r["query_index"]] = r[
                "selected"
            ]
    blocks = []
    for (robot, cond), given in answers.items():
        stimuli = bundle.robots[robot]
        table = np.array(
            [[float(a[i]) for i in range(len(stimuli.query_points))] for a in given.values()]
        )
        paths = [d.path for d in stimuli.demos(cond)]
        blocks.append(
            humanfit.observe(paths, stimuli.query_array(), stimuli.workspace_width, table, given)
        )
    return blocks


def test_the_fit_recovers_the_pilots_known_model(
    database_url: str,
    tmp_path: Path,
    stimulus_bundle: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    settings = prepared_settings(database_url, tmp_path, stimulus_bundle)
    auth = auth_of(settings)
    bundle = Bundle.from_json(json.loads(stimulus_bundle.read_text()))
    with client_for(settings) as client:
        result = run_http_pilot("", N_PILOT, seed=11, model=KNOWN, client=client)
        assert result["completed"] == N_PILOT, result["errors"]
        # Live data: none, so nothing to fit, said with the selection looked at.
        live = client.get("/api/admin/human-model", headers=auth)
        assert live.status_code == 409
        assert "mode live" in live.json()["detail"]

        response = client.get("/api/admin/human-model?mode=debug", headers=auth)
        assert response.status_code == 200, response.text
        report = response.json()
        json.dumps(report, allow_nan=False)
        n_queries = sum(len(r.query_points) for r in bundle.robots.values())
        assert report["n_participants"] == N_PILOT
        assert report["n_points"] == N_PILOT * n_queries
        assert set(report["parameters"]) == {"gamma", "weight", "d0", "lapse"}
        # The planner's values: the bundle's belief (the defaults where it names none).
        planned = {**vars(BeliefModel()), **bundle.hyperparameter("belief")}
        assert report["planner_config"] == {
            "gamma": planned["gamma"],
            "weight": planned["weight"],
            "d0": planned["d0"],
            "lapse": None,
        }
        for p in report["parameters"].values():
            lo, hi = p["ci95"]
            assert lo <= p["estimate"] <= hi
        assert report["parameters"]["gamma"]["estimate"] == pytest.approx(TRUTH["gamma"], rel=0.5)

        # The same data read from the exports and fitted directly: the same fit.
        blocks = blocks_from_exports(client, auth, bundle)
        direct = humanfit.fit(blocks)
        assert direct.n_points == report["n_points"]
        assert direct.log_likelihood == pytest.approx(report["log_likelihood"], rel=1e-9)
        for name, p in report["parameters"].items():
            assert p["estimate"] == pytest.approx(direct.values()[name], rel=1e-4)
        # The known model against the fit: the likelihood-ratio statistic 2 (LL_fit - LL_truth)
        # is >= 0 (the fit is the maximum) and, the answers being drawn from the truth,
        # chi2(4)-distributed: above its 1 - 1e-4 quantile (23.5) one run in 10,000. (Counting
        # the four 95 % intervals that cover the truth is no such test: gamma's and the
        # lapse's estimates move together, so two of them miss together in about 4 % of runs.)
        ratio = 2.0 * (direct.log_likelihood - humanfit.log_likelihood(blocks, TRUTH))
        assert -1e-6 <= ratio <= stats.chi2.ppf(1.0 - 1e-4, df=4), (ratio, report["parameters"])

        # One robot, one condition: a subset of the data.
        one = client.get("/api/admin/human-model?mode=debug&robot=A&condition=belief", headers=auth)
        assert one.status_code == 200
        subset = one.json()
        assert subset["robot"] == "A" and subset["condition"] == "belief"
        assert 0 < subset["n_participants"] < N_PILOT
        assert subset["n_points"] == subset["n_participants"] * len(bundle.robots["A"].query_points)
        blank = client.get("/api/admin/human-model?mode=debug&robot=&condition=", headers=auth)
        assert blank.json()["n_points"] == report["n_points"]

    # python -m app fit-human --json: the endpoint's JSON.
    from app.__main__ import main

    monkeypatch.setenv("CALIB_DATABASE_URL", database_url)
    monkeypatch.setenv("CALIB_VAR_DIR", str(tmp_path))
    out = tmp_path / "fit.json"
    config_path = tmp_path / "configs" / "fitted-pilot.json"
    code = main(
        ["fit-human", "--mode", "debug", "--json", str(out), "--write-config", str(config_path)]
    )
    assert code == 0
    assert json.loads(out.read_text()) == report
    table = capsys.readouterr().out
    assert f"fitted to {N_PILOT} participants" in table and "gamma" in table
    assert "wrote planner config 'fitted-pilot'" in table

    # ... and the config it wrote: the fitted belief, the provenance, loadable.
    config = load_config(config_path)
    assert config.version == "fitted-pilot"
    for name in ("gamma", "weight", "d0"):
        assert getattr(config.belief, name) == pytest.approx(
            report["parameters"][name]["estimate"], rel=1e-3
        )
    record = config.fitted_from
    assert record["n_participants"] == N_PILOT and record["n_points"] == report["n_points"]
    assert record["source_bundle_hash"] == bundle.content_hash
    assert record["selection"]["mode"] == "debug"
    assert record["fit"]["parameters"]["lapse"] == report["parameters"]["lapse"]
    # A second write refuses to replace it, before fitting anything.
    with pytest.raises(SystemExit, match="exists"):
        main(["fit-human", "--mode", "debug", "--write-config", str(config_path)])
    assert capsys.readouterr().out == ""
    assert main(["fit-human", "--mode", "debug", "--robot", "B", "--json", "-"]) == 0
    printed = capsys.readouterr().out
    assert json.loads(printed)["robot"] == "B", printed


def test_bad_requests_and_credentials(database_url: str, tmp_path: Path, stimulus_bundle: Path):
    settings = prepared_settings(database_url, tmp_path, stimulus_bundle)
    auth = auth_of(settings)
    with client_for(settings) as client:
        assert client.get("/api/admin/human-model").status_code == 401
        wrong = {"Authorization": "Bearer not-the-token"}
        assert client.get("/api/admin/human-model", headers=wrong).status_code == 401
        for query in ("robot=Z", "condition=random", "mode=everything", "include=all"):
            bad = client.get(f"/api/admin/human-model?{query}", headers=auth)
            assert bad.status_code == 422, query
            assert bad.json()["detail"][0]["loc"][-1] == query.split("=")[0]
        empty = client.get("/api/admin/human-model?mode=debug&robot=A", headers=auth)
        assert empty.status_code == 409
        assert "robot A" in empty.json()["detail"] and "mode debug" in empty.json()["detail"]


def test_the_cli_says_when_there_is_nothing_to_fit(
    database_url: str, tmp_path: Path, stimulus_bundle: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from app.__main__ import main

    prepared_settings(database_url, tmp_path, stimulus_bundle)
    monkeypatch.setenv("CALIB_DATABASE_URL", database_url)
    with pytest.raises(SystemExit, match="no reachability estimates to fit"):
        main(["fit-human", "--json", str(tmp_path / "x.json")])
    with pytest.raises(SystemExit, match="robot"):
        main(["fit-human", "--robot", "Z"])
    assert not (tmp_path / "x.json").exists()


def test_the_known_model_answers_bernoulli_with_its_lapse() -> None:
    """The pilot's simulated person, ``response="bernoulli"``: each point selected with
    (1 - lapse) b + lapse / 2, whatever b's side of 0.5."""
    from app.services.simulated import choose_estimate, draw_person

    rng = np.random.default_rng(3)
    person = draw_person(KNOWN, rng)
    assert person.gamma == TRUTH["gamma"] and person.lapse == TRUTH["lapse"]
    belief = np.array([0.05, 0.3, 0.5, 0.7, 0.95])
    draws = 20000
    counts = np.zeros(5)
    for _ in range(draws):
        counts[choose_estimate(person, belief, rng, "bernoulli")] += 1
    expected = (1 - TRUTH["lapse"]) * belief + TRUTH["lapse"] / 2
    assert counts / draws == pytest.approx(expected, abs=4 * np.sqrt(0.25 / draws))
    # The default stays the thresholded belief with flips.
    threshold = PilotModel()
    assert threshold.response == "threshold" and threshold.lapse is None
    with pytest.raises(ValueError):
        PilotModel(response="guess")  # type: ignore[arg-type]


def test_the_selection_is_the_analysis_selection(world: dict[str, Any]) -> None:
    """Completed participants by default, incomplete ones with include=partial, excluded
    ones never, one mode at a time; and data the model cannot pin down are fitted with
    their open interval ends reported, not refused."""
    from app.services.human_model import NoDataError, fit_human_model
    from app.services.observations import Selection
    from tests.app.admin_factory import RobotAnswers, add_participant

    session, stimulus_set = world["session"], world["set"]
    nothing = {"A": RobotAnswers(selected=[])}
    add_participant(session, stimulus_set, condition="belief", robots=nothing)
    add_participant(session, stimulus_set, condition="static", robots=nothing, status="active")
    excluded = add_participant(session, stimulus_set, condition="traversal", robots=nothing)
    excluded.excluded = True
    add_participant(session, stimulus_set, condition="belief", robots=nothing, mode="sandbox")
    session.commit()
    n_a = len(stimulus_set.bundle["robots"]["A"]["query_points"])

    completed = fit_human_model(session, Selection()).report
    assert (completed["n_participants"], completed["n_points"]) == (1, n_a)
    partial = fit_human_model(session, Selection(include_partial=True)).report
    assert (partial["n_participants"], partial["n_points"]) == (2, 2 * n_a)
    sandbox = fit_human_model(session, Selection(mode="sandbox")).report
    assert sandbox["n_participants"] == 1
    with pytest.raises(NoDataError, match="condition traversal"):
        fit_human_model(session, Selection(), condition="traversal")
    # Nobody selected anything: the lapse rate's lower end is the search bound.
    assert "lower" in completed["parameters"]["lapse"].get("open_ends", [])
    assert any("lapse" in note for note in completed["notes"])
    assert completed["parameters"]["lapse"]["ci95"][0] == humanfit.BOUNDS["lapse"][0]
