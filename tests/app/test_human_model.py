"""``GET /api/admin/human-model`` and ``python -m app fit-human``: the belief model fitted to
pilot participants who answer from a known model, through the real participant API."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy import stats

from app.services.analysis.pilot import run_http_pilot
from app.services.analysis.simulated import PilotModel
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
    answers: dict[tuple[str, str, Any], dict[str, dict[int, bool]]] = {}
    for r in rows:
        if r["participant_id"] in condition:
            # a traversal participant's draw of the robot's pool (the export's column)
            key = (r["robot"], condition[r["participant_id"]], r.get("draw"))
            answers.setdefault(key, {}).setdefault(r["participant_id"], {})[r["query_index"]] = r[
                "selected"
            ]
    blocks = []
    for (robot, cond, draw), given in answers.items():
        stimuli = bundle.robots[robot]
        table = np.array(
            [[float(a[i]) for i in range(len(stimuli.query_points))] for a in given.values()]
        )
        paths = [d.path for d in stimuli.demos(cond, None if draw is None else int(draw))]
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
        assert set(report["parameters"]) == {"gamma", "weight", "d0", "lapse", "tau"}
        assert report["intervals"] == "adjusted profile"
        assert set(report["interval_factors"]) == set(report["parameters"])
        # The planner's values: the bundle's belief (the defaults where it names none).
        planned = {**vars(BeliefModel()), **bundle.hyperparameter("belief")}
        assert report["planner_config"] == {
            "gamma": planned["gamma"],
            "weight": planned["weight"],
            "d0": planned["d0"],
            "lapse": None,
            "tau": 0.0,
        }
        for p in report["parameters"].values():
            lo, hi = p["ci95"]
            assert lo <= p["estimate"] <= hi

        # The same data read from the exports and fitted directly: the same fit.
        blocks = blocks_from_exports(client, auth, bundle)
        direct = humanfit.fit(blocks)
        assert direct.n_points == report["n_points"]
        # Two maximisations of the same answers, their blocks in another order: the same
        # maximum to the optimiser's tolerance (3e-6 of -819 seen on PostgreSQL), and the same
        # estimates to 2e-3 (1.1e-4 seen along a flat direction of the likelihood).
        assert direct.log_likelihood == pytest.approx(report["log_likelihood"], abs=1e-4)
        for name, p in report["parameters"].items():
            assert p["estimate"] == pytest.approx(direct.values()[name], rel=2e-3)
        # The known model against the fit: the likelihood-ratio statistic 2 (LL_fit - LL_truth)
        # is >= 0 (the fit is the maximum) and, the answers being drawn from the truth (the
        # Bernoulli reader: tau = 1), chi2(5)-distributed: above its 1 - 1e-4 quantile (25.7)
        # one run in 10,000. (Counting the five 95 % intervals that cover the truth is no
        # such test: gamma's, the weight's and tau's estimates move together, so they miss
        # together.)
        truth = {**TRUTH, "tau": humanfit.BERNOULLI_TAU}
        ratio = 2.0 * (direct.log_likelihood - humanfit.log_likelihood(blocks, truth))
        assert -1e-6 <= ratio <= stats.chi2.ppf(1.0 - 1e-4, df=5), (ratio, report["parameters"])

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
    from app.services.analysis.simulated import choose_estimate, draw_person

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
    from app.services.analysis.human_model import NoDataError, fit_human_model
    from app.services.analysis.observations import Selection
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


def test_adaptive_participants_are_fitted_with_the_demos_they_saw(world: dict[str, Any]) -> None:
    """An adaptive participant's demonstrations are planned live and stored with them: the
    fit pairs their estimate with those (the bundle's belief demonstration where a plan fell
    back, or was never made), in a block of their own, and the route answers with them
    counted, never a 500."""
    from app.main import create_app
    from app.models import PlannedDemo
    from app.services.analysis.human_model import blocks_of, fit_human_model
    from app.services.analysis.observations import Selection
    from tests.app.admin_factory import AUTH, RobotAnswers, add_participant

    session, stimulus_set = world["session"], world["set"]
    bundle = Bundle.from_json(stimulus_set.bundle)
    robot = bundle.robots["A"]
    some = {"A": RobotAnswers(selected=[0, 3, 5, 8]), "B": RobotAnswers(selected=[1, 2])}
    for condition in ("belief", "static", "traversal"):
        add_participant(session, stimulus_set, condition=condition, robots=some)
    adaptive = add_participant(session, stimulus_set, condition="adaptive", robots=some)
    planned = stimulus_set.bundle["robots"]["A"]["conditions"]["static"]["demos"][1]
    session.add_all(
        [
            PlannedDemo(
                participant_id=adaptive.id, robot="A", demo_index=1, status="planned", demo=planned
            ),
            PlannedDemo(
                participant_id=adaptive.id,
                robot="A",
                demo_index=2,
                status="fallback",
                fallback=True,
                reason="queued past the time budget",
            ),
        ]
    )
    session.commit()

    data = blocks_of(session, Selection())
    belief = robot.demos("belief")
    shown = [belief[0], robot.demos("static")[1], belief[2], belief[3]]
    expected = humanfit.path_distances(
        [d.path for d in shown], robot.query_array(), robot.workspace_width
    )
    mine = [b for b in data.blocks if b.rows == (adaptive.public_id,)]
    assert len(mine) == 2  # robots A and B, each in a block of its own
    (own,) = [b for b in mine if np.array_equal(b.distances, expected)]
    assert own.selected.tolist() == [float(i in {0, 3, 5, 8}) for i in range(36)]
    assert "1 adaptive participants" in data.notes[0] and "1 planned live" in data.notes[0]

    report = fit_human_model(session, Selection(), condition="adaptive").report
    assert report["n_participants"] == 1 and report["condition"] == "adaptive"
    with TestClient(create_app(world["settings"])) as client:
        response = client.get("/api/admin/human-model", headers=AUTH)
        assert response.status_code == 200, response.text
        everyone = response.json()
        assert everyone["n_participants"] == 4
        assert any("adaptive participants" in note for note in everyone["notes"])
        one = client.get("/api/admin/human-model?condition=adaptive&robot=B", headers=AUTH)
        assert one.status_code == 200, one.text
        assert one.json()["n_points"] == len(bundle.robots["B"].query_points)


# -- the pilots' own parameters, recovered -----------------------------------------------------

COVERAGE_SEEDS = range(12)
COVERAGE_N = 60  # simulated participants per seed, as a small pilot
COVERED_AT_LEAST = 9
# An interval that covers with probability c misses in 4 of 12 seeds or more with
# probability P(Binomial(12, 1 - c) >= 4): 0.0022 at c = 0.95, 0.026 at c = 0.90, the
# lowest of the measured coverages (over 100 seeds, docs/belief-model.md: gamma and the
# weight 95 and 93 % on the default pilot, 90 and 94 % on the Bernoulli pilot). So a
# false failure of a count has probability <= 0.026, of the test (two counts) <= 0.05 on
# the Bernoulli pilot and <= 0.015 on the default one. The seeds are fixed: what the test
# catches is a change that makes the intervals miss, as the fit before tau (the Bernoulli
# reader, intervals unadjusted) does on the default pilot: it covers gamma in none of
# these seeds.


def coverage(blocks_per_seed: list[list[Any]], truth: dict[str, float], **options: Any) -> dict:
    counts = dict.fromkeys(truth, 0)
    for blocks in blocks_per_seed:
        result = humanfit.fit(blocks, **options)
        for name, value in truth.items():
            interval = result.parameters[name].ci95
            assert interval is not None
            counts[name] += interval[0] <= value <= interval[1]
    return counts


@pytest.mark.parametrize("response", ["threshold", "bernoulli"])
def test_the_intervals_cover_the_pilots_parameters_over_seeds(
    stimulus_bundle: Path, response: str
) -> None:
    """Pilots of 60 drawn as the pilot command draws them (:func:`simulate_estimates`: the
    pilot's person, belief and estimate, each with their own gamma and lapse rate), from
    the default pilot (the planner's own reader, b > 0.5) and from ``--response
    bernoulli``: gamma's and the weight's 95 % intervals cover the pilot's values in at
    least 9 of 12 seeds each."""
    from app.services.analysis.human_model import blocks_of_simulated
    from app.services.analysis.simulated import model_from_bundle, simulate_estimates

    bundle = Bundle.from_json(json.loads(stimulus_bundle.read_text()))
    model = dataclasses.replace(model_from_bundle(bundle), response=response)
    truth = {"gamma": model.belief.gamma, "weight": model.belief.weight}
    data = [
        blocks_of_simulated(
            bundle, simulate_estimates(bundle, COVERAGE_N, np.random.default_rng(seed), model)
        )
        for seed in COVERAGE_SEEDS
    ]
    counts = coverage(data, truth)
    assert all(n >= COVERED_AT_LEAST for n in counts.values()), (response, counts)
    if response == "threshold":
        # The criterion has teeth: the Bernoulli reader (tau = 1) with unadjusted profile
        # intervals, the fit before tau, fails it on the same data.
        before = coverage(data, truth, fixed={"tau": humanfit.BERNOULLI_TAU}, robust=False)
        assert before["gamma"] < COVERED_AT_LEAST, before


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_a_default_pilot_of_60_covers_its_gamma_and_weight(
    database_url: str, tmp_path: Path, stimulus_bundle: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The default pilot through the participant API (the planner's simulated participant,
    gamma 300 and weight 0.5 from the bundle): the route's intervals cover both, where the
    Bernoulli reader's fit of the same answers put gamma far above 300. The server's own
    draws (conditions among ties, robot order, the game's seeds) come from a seeded
    generator here, so the run, and the test, are reproducible: unseeded, one of the two
    intervals would miss in about one run in eight (they cover in 95 and 93 % of seeds)."""
    import random

    from app.services.analysis.simulated import model_from_bundle
    from app.services.participant import assignment

    monkeypatch.setattr(assignment, "_random", random.Random(60))
    settings = prepared_settings(database_url, tmp_path, stimulus_bundle)
    auth = auth_of(settings)
    bundle = Bundle.from_json(json.loads(stimulus_bundle.read_text()))
    model = model_from_bundle(bundle)
    truth = {"gamma": model.belief.gamma, "weight": model.belief.weight}
    with client_for(settings) as client:
        result = run_http_pilot("", 60, seed=1, model=model, client=client)
        assert result["completed"] == 60, result["errors"]
        response = client.get("/api/admin/human-model?mode=debug", headers=auth)
        assert response.status_code == 200, response.text
        report = response.json()
        blocks = blocks_from_exports(client, auth, bundle)
    assert report["n_participants"] == 60
    for name, value in truth.items():
        lo, hi = report["parameters"][name]["ci95"]
        assert lo <= value <= hi, (name, report["parameters"])
    before = humanfit.fit(blocks, fixed={"tau": humanfit.BERNOULLI_TAU}, robust=False)
    gamma_lo, _hi = before.parameters["gamma"].ci95 or (0.0, 0.0)
    assert gamma_lo > truth["gamma"], before.parameters["gamma"]


def test_a_second_database_with_the_same_set_id_is_fitted_on_its_own_demonstrations(
    tmp_path: Path,
) -> None:
    """The demonstrations' distances are remembered across fits: by the set's content, not
    its id, which another database (a reset study, a second app in the process) gives to
    other demonstrations."""
    from app.services.analysis import human_model
    from app.services.analysis.observations import Selection
    from tests.app.admin_factory import (
        RobotAnswers,
        add_participant,
        session_for,
        settings_for,
        store_bundle,
    )
    from tests.support.bundle import synthetic_bundle

    moved = synthetic_bundle()
    for demo in moved["robots"]["A"]["conditions"]["belief"]["demos"]:
        demo["ee"] = [[x * 0.5, y * 0.5] for x, y in demo["ee"]]  # other paths, same id
    moved["content_hash"] = "moved-" + moved["content_hash"][6:]

    def blocks(name: str, bundle: dict[str, Any] | None) -> list[humanfit.Block]:
        url = f"sqlite:///{(tmp_path / f'{name}.sqlite3').as_posix()}"
        session = session_for(settings_for(url, tmp_path / name))
        stimulus_set = store_bundle(session, bundle)
        assert stimulus_set.id == 1
        answers = {"A": RobotAnswers(selected=[0, 3, 7])}
        add_participant(session, stimulus_set, condition="belief", robots=answers)
        try:
            return human_model.blocks_of(session, Selection(), robot="A").blocks
        finally:
            session.close()

    human_model._distances.clear()
    alone = blocks("alone", moved)
    human_model._distances.clear()
    blocks("first", None)  # the synthetic set, id 1, fitted first
    after = blocks("second", moved)
    assert len(after) == len(alone) == 1
    np.testing.assert_array_equal(after[0].distances, alone[0].distances)
