"""The human model's maximum-likelihood fit (planner.humanfit): the likelihood is the
belief model's read by the response model (lapse, sharpness tau), the gradient is the
likelihood's, the participants' scores add up to it, known parameters are recovered with
intervals that cover them on the study's stimulus geometry, and a fitted set becomes a
planner config that ``python -m planner generate`` plans with."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import special

from planner import humanfit as hf
from planner.belief import BeliefModel, NoisyOrModel, belief_after
from planner.config import DEFAULT_CONFIG, load_config
from planner.stimuli import CONDITIONS, Bundle

ROOT = Path(__file__).resolve().parents[2]
# not the defaults; tau 1: the reader who marks each point with probability b(x)
TRUTH = {"gamma": 150.0, "weight": 0.7, "d0": 0.02, "lapse": 0.08, "tau": 1.0}
SEEDS = range(5)
PER_CONDITION = 10


@pytest.fixture(scope="module")
def bundle(stimulus_bundle: Path) -> Bundle:
    """The study's stimuli: the planner's bundle (synthetic with TEST_STIMULI=synthetic)."""
    return Bundle.from_json(json.loads(stimulus_bundle.read_text()))


def designs(bundle: Bundle) -> list[tuple[str, str, list[np.ndarray], np.ndarray, float]]:
    """(robot, condition, demo paths, query points, workspace width) of every block."""
    return [
        (name, c, [d.path for d in robot.demos(c)], robot.query_array(), robot.workspace_width)
        for name, robot in bundle.robots.items()
        for c in CONDITIONS
    ]


def read(b: np.ndarray, lapse: float, tau: float) -> np.ndarray:
    """The response model from its definition: lapse / 2 + (1 - lapse) s(logit b / tau)."""
    return lapse / 2 + (1 - lapse) * special.expit(special.logit(b) / tau)


def simulate(
    bundle: Bundle,
    truth: dict[str, float],
    seed: int,
    kind: str = "mixture",
    per_condition: int = PER_CONDITION,
) -> list[hf.Block]:
    """Answers drawn from the model: each point "reachable" with lapse / 2 + (1 - lapse)
    s(logit b / tau), b from planner.belief (not from the module under test)."""
    rng = np.random.default_rng(seed)
    fields = {k: v for k, v in truth.items() if k not in ("lapse", "tau")}
    model = NoisyOrModel(**fields) if kind == "noisy_or" else BeliefModel(**fields)
    blocks = []
    for _robot, condition, paths, points, width in designs(bundle):
        b = belief_after(model, points, paths, width)
        p = read(b, truth["lapse"], truth.get("tau", 1.0))
        answers = rng.random((per_condition, len(points))) < p
        people = [f"{condition}-{i}" for i in range(per_condition)]
        blocks.append(hf.observe(paths, points, width, answers, people))
    return blocks


def test_the_likelihood_is_the_belief_models(bundle: Bundle) -> None:
    rng = np.random.default_rng(0)
    for tau in (1.0, 0.3, 2.5):
        values = {"gamma": 220.0, "weight": 0.6, "d0": 0.015, "lapse": 0.1, "tau": tau}
        for kind, model in (
            ("mixture", BeliefModel(gamma=220.0, weight=0.6, d0=0.015)),
            ("noisy_or", NoisyOrModel(gamma=220.0)),
        ):
            blocks, expected = [], 0.0
            for _robot, _c, paths, points, width in designs(bundle):
                answers = rng.random((3, len(points))) < 0.5
                blocks.append(hf.observe(paths, points, width, answers))
                b = belief_after(model, points, paths, width)
                p = read(b, 0.1, tau)
                if tau == 1.0:  # the Bernoulli reader: b itself, less the lapse
                    assert p == pytest.approx(0.9 * b + 0.05)
                expected += float(np.sum(np.where(answers, np.log(p), np.log1p(-p))))
                assert hf.selection_probability(blocks[-1], values, kind) == pytest.approx(p)
            assert hf.log_likelihood(blocks, values, kind) == pytest.approx(expected, rel=1e-10)


def test_tau_to_zero_is_the_threshold_reader(bundle: Bundle) -> None:
    """At the search bound's tau = 0.01 a point is marked with probability 1 - lapse / 2
    where b > 0.5 and lapse / 2 where b < 0.5 (the planner's reader, with a lapse), but
    within a hair of b = 0.5."""
    _robot, _c, paths, points, width = designs(bundle)[0]
    b = belief_after(BeliefModel(), points, paths, width)
    block = hf.observe(paths, points, width, np.zeros(len(points)))
    values = {**hf.DEFAULTS, "lapse": 0.1, "tau": hf.BOUNDS["tau"][0]}
    p = hf.selection_probability(block, values)
    clear = np.abs(special.logit(b)) > 0.1
    assert clear.sum() > len(points) // 2
    assert p[clear] == pytest.approx(np.where(b[clear] > 0.5, 0.95, 0.05), abs=1e-4)


def test_a_missing_answer_is_left_out() -> None:
    paths = [np.array([[0.0, 0.0], [0.1, 0.0]])]
    points = np.array([[0.0, 0.01], [0.05, 0.2], [0.3, 0.3]])
    answers = np.array([[1.0, np.nan, 0.0], [1.0, 1.0, np.nan]])
    block = hf.observe(paths, points, 0.4, answers, ["a", "b"])
    assert block.answered.tolist() == [2, 1, 1] and block.selected.tolist() == [2, 1, 0]
    assert block.n_points == 4


@pytest.mark.parametrize("kind", ["mixture", "noisy_or"])
def test_the_gradient_is_the_likelihoods(bundle: Bundle, kind: str) -> None:
    data = hf._Data(simulate(bundle, TRUTH, seed=9, per_condition=3))
    values = {"gamma": 260.0, "weight": 0.4, "d0": 0.012, "lapse": 0.07, "tau": 0.6}
    _ll, grad = hf._evaluate(data, kind, values, 0.5, grad=True)
    for name in hf.PARAMETERS[kind]:
        z, h = hf._to_z(name, values[name]), 1e-6
        up = {**values, name: hf._from_z(name, z + h)}
        down = {**values, name: hf._from_z(name, z - h)}
        numeric = (
            hf._evaluate(data, kind, up, 0.5, False)[0]
            - hf._evaluate(data, kind, down, 0.5, False)[0]
        ) / (2 * h)
        assert grad[name] == pytest.approx(numeric, rel=1e-5, abs=1e-6), name


@pytest.mark.parametrize("kind", ["mixture", "noisy_or"])
def test_the_participants_scores_add_up_to_the_gradient(bundle: Bundle, kind: str) -> None:
    """Each person's score is the gradient of their own answers' log-likelihood: over all
    the people, the gradient; for one person, the gradient of their answers alone."""
    blocks = simulate(bundle, TRUTH, seed=4, per_condition=3)
    data = hf._Data(blocks)
    assert len(data.clusters) == 9 and data.answer.size == data.n_points
    values = {"gamma": 260.0, "weight": 0.4, "d0": 0.012, "lapse": 0.07, "tau": 0.6}
    names = hf.PARAMETERS[kind]
    scores = hf._participant_scores(data, kind, values, 0.5, names)
    _ll, grad = hf._evaluate(data, kind, values, 0.5, grad=True)
    assert scores.sum(axis=0) == pytest.approx([grad[n] for n in names], rel=1e-9)
    first = data.clusters.index("belief-0")
    alone = [
        hf.block_of(b.distances, b.answers[[b.rows.index("belief-0")]], ["belief-0"])
        for b in blocks
        if b.answers is not None and "belief-0" in b.rows
    ]
    _ll, own = hf._evaluate(hf._Data(alone), kind, values, 0.5, grad=True)
    assert scores[first] == pytest.approx([own[n] for n in names], rel=1e-9)


def test_known_parameters_are_recovered_within_their_intervals(bundle: Bundle) -> None:
    """Five data sets simulated from TRUTH on the study's stimuli (10 people per condition,
    each answering every query point of every robot), and five from a sharper reader
    (tau 0.3): a 95 % interval misses with probability 0.05, so at most one miss in five
    is allowed per parameter."""
    for truth in (TRUTH, {**TRUTH, "tau": 0.3}):
        _recovered(bundle, truth)


def _recovered(bundle: Bundle, truth: dict[str, float]) -> None:
    covered = {name: 0 for name in truth}
    for seed in SEEDS:
        result = hf.fit(simulate(bundle, truth, seed))
        assert result.converged
        assert result.n_participants == 3 * PER_CONDITION
        n_queries = sum(len(r.query_points) for r in bundle.robots.values())
        assert result.n_points == PER_CONDITION * len(CONDITIONS) * n_queries
        assert result.log_likelihood == pytest.approx(
            hf.log_likelihood(simulate(bundle, truth, seed), result.values())
        )
        assert result.intervals == "adjusted profile"
        for name, parameter in result.parameters.items():
            assert parameter.ci95 is not None
            lo, hi = parameter.ci95
            assert lo <= parameter.estimate <= hi, name
            covered[name] += lo <= truth[name] <= hi
    assert all(count >= len(SEEDS) - 1 for count in covered.values()), (truth, covered)


def test_the_profile_interval_is_where_the_likelihood_drops_by_1_92(bundle: Bundle) -> None:
    """1.92 times the participant-level factor; without the people's rows, 1.92 itself."""
    blocks = simulate(bundle, TRUTH, seed=3)
    pooled = [hf.Block(b.distances, b.selected, b.answered) for b in blocks]
    for data in (blocks, pooled):
        result = hf.fit(data)
        for name in ("gamma", "tau"):
            drop = hf.PROFILE_DROP * result.interval_factors.get(name, 1.0)
            for end in result.parameters[name].ci95 or ():
                # the profile at the interval's end: the others maximised afresh, 6 starts
                profile = hf.fit(data, fixed={name: end}, intervals=False).log_likelihood
                assert profile == pytest.approx(result.log_likelihood - drop, abs=0.02)
    assert result.intervals == "profile" and not result.interval_factors
    assert any("not adjusted for the participants" in note for note in result.notes)


def test_the_intervals_widen_for_people_who_differ(bundle: Bundle) -> None:
    """Half the people never lapse and half lapse at 0.3: their numbers of coin flips
    spread far beyond the binomial's of one shared lapse rate of 0.15, and the
    participant-level factor widens the lapse's interval; people who share the rate keep
    it near 1."""

    def answers(lapses: tuple[float, ...]) -> list[hf.Block]:
        rng = np.random.default_rng(0)
        model = BeliefModel(gamma=150.0, weight=0.7, d0=0.02)
        blocks = []
        for _robot, condition, paths, points, width in designs(bundle):
            b = belief_after(model, points, paths, width)
            p = np.array([read(b, lapses[i % len(lapses)], 1.0) for i in range(20)])
            names = [f"{condition}-{i}" for i in range(20)]
            blocks.append(hf.observe(paths, points, width, rng.random(p.shape) < p, names))
        return blocks

    differing = hf.fit(answers((0.0, 0.3)))
    alike = hf.fit(answers((0.15,)))
    assert differing.interval_factors["lapse"] > 2.5
    assert alike.interval_factors["lapse"] < 1.8
    assert differing.intervals == alike.intervals == "adjusted profile"


def test_noisy_or_recovers_gamma_and_lapse(bundle: Bundle) -> None:
    truth = {"gamma": 80.0, "lapse": 0.1, "tau": 1.0}
    covered = {"gamma": 0, "lapse": 0, "tau": 0}
    for seed in SEEDS:
        result = hf.fit(simulate(bundle, truth, seed, kind="noisy_or"), kind="noisy_or")
        assert set(result.parameters) == {"gamma", "lapse", "tau"}
        assert isinstance(result.model(), NoisyOrModel)
        for name, parameter in result.parameters.items():
            assert parameter.ci95 is not None
            covered[name] += parameter.ci95[0] <= truth[name] <= parameter.ci95[1]
    assert all(count >= len(SEEDS) - 1 for count in covered.values()), covered


def test_fixed_parameters_and_the_fast_path_for_one_person(bundle: Bundle) -> None:
    """One person's answers about one robot after its demonstrations: gamma alone, with
    the rest held, no intervals, one start."""
    name, robot = next(iter(bundle.robots.items()))
    paths = [d.path for d in robot.demos("belief")]
    points = robot.query_array()
    p = hf.selection_probability(
        hf.observe(paths, points, robot.workspace_width, np.zeros(len(points))), TRUTH
    )
    answers = np.random.default_rng(5).random(len(points)) < p
    block = hf.observe(paths, points, robot.workspace_width, answers, ["me"])
    held = {"weight": 0.7, "d0": 0.02, "lapse": 0.08, "tau": 1.0}
    fast = hf.fit([block], fixed=held, intervals=False, n_starts=1, start={"gamma": 300.0})
    assert fast.n_participants == 1 and fast.n_points == len(points)
    assert fast.intervals == "none" and fast.parameters["gamma"].ci95 is None
    for key, value in held.items():
        assert fast.parameters[key].fixed and fast.parameters[key].estimate == value
    assert hf.BOUNDS["gamma"][0] <= fast.values()["gamma"] <= hf.BOUNDS["gamma"][1]
    full = hf.fit([block], fixed=held)
    assert full.values()["gamma"] == pytest.approx(fast.values()["gamma"], rel=1e-3)
    assert fast.n_evaluations < full.n_evaluations
    # 36 answers say little: the interval is wide, and reported as such
    lo, hi = full.parameters["gamma"].ci95 or (0.0, 0.0)
    assert hi / lo > 1.5


def test_an_unbounded_parameter_is_reported_open() -> None:
    """Every point far from the path, every answer "no": the model cannot tell how fast a
    belief rises near a path, and the lapse rate's lower end is the search bound."""
    paths = [np.array([[0.0, 0.0], [0.01, 0.0]])]
    points = np.array([[0.3, 0.3], [-0.3, 0.35], [0.35, -0.3]])
    block = hf.observe(paths, points, 1.0, np.zeros((20, 3), bool))
    result = hf.fit([block], fixed={"weight": 0.5, "d0": 0.01})
    assert "lower" in result.parameters["lapse"].open_ends
    assert result.parameters["lapse"].ci95 is not None
    assert result.parameters["lapse"].ci95[0] == hf.BOUNDS["lapse"][0]
    assert any("lapse" in note for note in result.notes)


def test_nothing_to_fit_is_refused() -> None:
    with pytest.raises(hf.FitError, match="no answers"):
        hf.fit([])
    block = hf.observe([np.zeros((2, 2))], np.ones((2, 2)), 1.0, [True, False])
    with pytest.raises(hf.FitError, match="unknown parameter"):
        hf.fit([block], fixed={"weight": 0.5}, kind="noisy_or")
    with pytest.raises(hf.FitError, match="outside"):
        hf.fit([block], fixed={"lapse": 2.0})
    with pytest.raises(hf.FitError, match="kind"):
        hf.fit([block], kind="bayes")


def test_the_shipped_configs_are_unchanged_by_the_new_field() -> None:
    config = load_config()
    assert "fitted_from" not in config.to_dict()
    assert config.to_dict() == {
        k: v for k, v in json.loads(DEFAULT_CONFIG.read_text()).items() if k != "fitted_from"
    }


def tiny_config() -> dict:
    """The tuned config cut down to one robot, one demonstration and coarse grids."""
    raw = load_config().to_dict()
    raw["robots"] = ["A"]
    raw["demos_per_robot"] = 1
    raw["workers"] = 1
    raw["taskplan"].update(n_starts=1, n_targets=2)
    raw["remp"].update(n_waypoints=8, max_iter=100)
    raw["traversal"].update(n_seeds=2)
    raw["ground_truth"]["resolution"] = {"A": 0.02, "B": 0.02, "C": 0.1}
    return raw


def test_a_fitted_set_becomes_a_config_that_generate_plans_with(
    bundle: Bundle, tmp_path: Path, planner_cache_dir: Path
) -> None:
    from planner.config import from_dict

    result = hf.fit(simulate(bundle, TRUTH, seed=0), intervals=False)
    base = from_dict({**tiny_config(), "version": "tiny"})
    config = hf.fitted_config(base, result, "fitted-test", {"source_bundle": "abc"})
    assert config.version == "fitted-test"
    for name in ("gamma", "weight", "d0"):  # to 4 significant digits
        assert getattr(config.belief, name) == pytest.approx(result.values()[name], rel=1e-3)
        assert getattr(config.belief, name) == float(f"{result.values()[name]:.4g}")
    assert config.belief.prior == base.belief.prior
    assert config.remp == base.remp and config.taskplan == base.taskplan
    record = config.fitted_from
    assert record["source_bundle"] == "abc" and record["base_version"] == "tiny"
    assert record["base_hash"] == base.hash()
    assert record["fit"]["parameters"]["lapse"]["estimate"] == result.values()["lapse"]
    assert config.hash() != base.hash()

    path = tmp_path / "fitted.json"
    path.write_text(json.dumps(config.to_dict(), indent=2))
    assert load_config(path) == config
    out = tmp_path / "stimuli.json"
    proc = subprocess.run(
        [sys.executable, "-m", "planner", "generate", "--config", str(path), "--out", str(out)],
        cwd=ROOT,
        env={**os.environ, "CALIB_CACHE_DIR": str(planner_cache_dir)},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    written = Bundle.from_json(json.loads(out.read_text()))
    assert written.hyperparameters["version"] == "fitted-test"
    assert written.hyperparameter("belief")["gamma"] == pytest.approx(config.belief.gamma)
    assert written.hyperparameters["fitted_from"]["fit"]["n_points"] == result.n_points


def test_a_fit_of_one_kind_cannot_replace_another() -> None:
    block = hf.observe([np.zeros((2, 2))], np.ones((3, 2)), 1.0, [True, False, True])
    result = hf.fit([block], kind="noisy_or", intervals=False, n_starts=1)
    with pytest.raises(hf.FitError, match="noisy_or"):
        hf.fitted_config(load_config(), result, "x", {})
