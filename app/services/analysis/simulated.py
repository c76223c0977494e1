"""The simulated participant: the paper's simulated human with per-participant noise, for
the pilot (over HTTP, :mod:`app.services.analysis.pilot`) and the power estimate (in process,
:mod:`app.services.analysis.power`). Pure: no HTTP, no database.

- belief: :mod:`planner.belief` (the one model of the project) after the condition's
  demonstrations, evaluated at the query points and the game's objects, with the
  participant's own ``gamma = gamma0 * exp(N(0, gamma_sd))``;
- estimate, by the model's ``response``: ``"threshold"`` (the default) ``{x : b(x) > 0.5}``
  (as in the simulation), each point then flipped with the participant's lapse rate;
  ``"bernoulli"`` each point selected with probability ``(1 - lapse) b(x) + lapse / 2``,
  the response model the human-model fit assumes (:mod:`planner.humanfit`). The lapse
  rate is the model's ``lapse`` for everyone when set, else ``~ U(0, lapse_max)``. With
  ``gamma_sd = 0``, ``response = "bernoulli"`` and ``lapse`` set, every participant answers
  from one known belief model, so a fit of their answers can be checked against it;
- probes (docs/protocol.md, section 9): answered as the estimate is, from the belief after
  the demonstrations seen before the probe, so an adaptive participant's demonstrations
  are planned from a simulated person's answers;
- game: :class:`planner.human.BoltzmannHuman` over ``b`` at the objects, with the
  participant's temperature ``T0 * exp(N(0, temperature_sd))``;
- Likert ratings: ordinal from a latent score: ``1 + 6 * s + u + e``, rounded and
  clipped to 1..7, with ``u ~ N(0, bias_sd)`` the participant's response bias (the
  same for all items and robots) and ``e ~ N(0, noise_sd)`` per answer; ``s`` is the
  participant's confidence ``c = mean |2 b(x) - 1|`` over the query points for
  reachability and predictability, and ``(c + g) / 2`` for reliability and trust,
  where ``g = (reward + 2) / 4`` is how well the game went (0 for -2, 1 for +2).

See docs/analysis.md, "Pilot model".
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal, get_args

import numpy as np

from app.participant_client import RobotContext
from app.vocabulary import ADAPTIVE, CONDITIONS, DRAWN, LIKERT_ITEMS
from planner.belief import (
    BeliefModel,
    belief_after,
    estimate_with_lapses,
    make_model,
    squared_distance_to_path,
)
from planner.game import (
    GameObject,
    GameState,
    apply_human_move,
    new_game,
    robot_rng,
    with_move,
)
from planner.human import (
    DEFAULT_TEMPERATURE,
    BoltzmannHuman,
    action_values,
    choice_probabilities,
)
from planner.metrics import iou_of_indices
from planner.stimuli import Bundle

Response = Literal["threshold", "bernoulli"]
RESPONSES: tuple[Response, ...] = get_args(Response)


@dataclass(frozen=True)
class PilotModel:
    belief: BeliefModel = field(default_factory=BeliefModel)
    gamma_sd: float = 0.5
    temperature: float = DEFAULT_TEMPERATURE
    temperature_sd: float = 0.5
    lapse_max: float = 0.15
    bias_sd: float = 0.7
    noise_sd: float = 0.9
    response: Response = "threshold"  # how an estimate is drawn from the belief
    lapse: float | None = None  # everyone's lapse rate; None: each draws U(0, lapse_max)

    def __post_init__(self) -> None:
        if self.response not in RESPONSES:
            raise ValueError(f"response: expected one of {list(RESPONSES)}, got {self.response!r}")
        if self.lapse is not None and not 0.0 <= self.lapse <= 1.0:
            raise ValueError(f"lapse: expected in [0, 1], got {self.lapse}")
        if self.gamma_sd < 0:
            raise ValueError("gamma_sd must be >= 0")


def model_from_bundle(bundle: Bundle | None) -> PilotModel:
    """The pilot model with the belief and human parameters the bundle was planned with
    (``hyperparameters.belief``, ``hyperparameters.human.temperature``), else the defaults."""
    if bundle is None:
        return PilotModel()
    belief = bundle.hyperparameter("belief")
    fields = {k: float(belief[k]) for k in ("gamma", "d0", "weight", "prior") if k in belief}
    temperature = bundle.hyperparameter("human").get("temperature", DEFAULT_TEMPERATURE)
    # The kind too (the mixture, or the noisy-OR of a sensitivity run's bundle).
    model = make_model(str(belief.get("kind", "mixture")), **fields)
    return PilotModel(belief=model, temperature=float(temperature))


@dataclass(frozen=True)
class SimulatedPerson:
    gamma: float
    temperature: float
    lapse: float
    bias: float
    age: int
    gender: str


GENDERS = ("female", "male", "non-binary", "prefer not to say")
GENDER_P = (0.45, 0.5, 0.03, 0.02)


def draw_person(model: PilotModel, rng: np.random.Generator) -> SimulatedPerson:
    gamma = float(model.belief.gamma * np.exp(rng.normal(0.0, model.gamma_sd)))
    temperature = float(model.temperature * np.exp(rng.normal(0.0, model.temperature_sd)))
    lapse = float(rng.uniform(0.0, model.lapse_max))  # drawn even when fixed: same stream
    return SimulatedPerson(
        gamma=gamma,
        temperature=temperature,
        lapse=lapse if model.lapse is None else float(model.lapse),
        bias=float(rng.normal(0.0, model.bias_sd)),
        age=int(np.clip(round(rng.normal(36, 10)), 18, 80)),
        gender=str(rng.choice(GENDERS, p=GENDER_P)),
    )


def belief_at(
    model: PilotModel,
    person: SimulatedPerson,
    points: np.ndarray,
    paths: Sequence[np.ndarray],
    workspace_width: float,
) -> np.ndarray:
    """The person's belief at ``points`` (M, 2) after the demos' end-effector ``paths``."""
    # The person's own gamma in the study's model (of the study's kind).
    belief_model = replace(model.belief, gamma=person.gamma)
    return belief_after(belief_model, points, list(paths), workspace_width)


def belief_from_distances(
    model: PilotModel, person: SimulatedPerson, distances: Sequence[np.ndarray]
) -> np.ndarray:
    """:func:`planner.belief.belief_after` from precomputed normalised squared distances
    (one (M,) array per demo), the same update formula (tested equal), for the power runs:
    the distances do not depend on the participant, only gamma does."""
    m = model.belief
    shape = distances[0].shape if distances else (0,)
    if m.KIND == "noisy_or":
        b = np.zeros(shape)
        for d in distances:
            b = b + (1.0 - b) * np.exp(-person.gamma * d)
        return b
    b = np.full(shape, m.prior)
    for d in distances:
        ratio = m.weight * np.exp(-person.gamma * (d - m.d0)) + (1.0 - m.weight)
        num = b * ratio
        b = num / (num + (1.0 - b))
    return b


def choose_estimate(
    person: SimulatedPerson,
    belief: np.ndarray,
    rng: np.random.Generator,
    response: Response = "threshold",
) -> list[int]:
    """The indices of the points the person selects as reachable (module docstring)."""
    if response == "bernoulli":
        p = (1.0 - person.lapse) * np.asarray(belief) + person.lapse / 2.0
        return [int(i) for i in np.flatnonzero(rng.random(np.shape(belief)) < p)]
    # the simulation's participant (planner.belief): {b > 0.5}, with lapses
    return [int(i) for i in np.flatnonzero(estimate_with_lapses(belief, rng, person.lapse))]


def confidence(belief: np.ndarray) -> float:
    return float(np.mean(np.abs(2.0 * belief - 1.0))) if belief.size else 0.0


def choose_ratings(
    model: PilotModel,
    person: SimulatedPerson,
    belief: np.ndarray,
    reward: float | None,
    rng: np.random.Generator,
) -> dict[str, int]:
    c = confidence(belief)
    g = 0.5 if reward is None else float(np.clip((reward + 2.0) / 4.0, 0.0, 1.0))
    scores = {
        "reachability": c,
        "predictability": c,
        "reliability": (c + g) / 2,
        "trust": (c + g) / 2,
    }
    return {
        item: int(
            np.clip(round(1 + 6 * scores[item] + person.bias + rng.normal(0, model.noise_sd)), 1, 7)
        )
        for item in LIKERT_ITEMS
    }


def _paths(demos: Sequence[Mapping[str, Any]]) -> list[np.ndarray]:
    return [np.asarray(d["ee"], dtype=float).reshape(-1, 2) for d in demos]


def _points(items: Sequence[Mapping[str, Any]]) -> np.ndarray:
    return np.array([[float(p["x"]), float(p["y"])] for p in items], dtype=float).reshape(-1, 2)


def _width(workspace: Mapping[str, Any]) -> float:
    lo, hi = workspace["x"]
    return float(hi) - float(lo)


# -- in process (power) ----------------------------------------------------------------------


def _demo_sets(robot: Any, condition: str) -> list[Sequence[Any]]:
    """The demo sets a participant of ``condition`` can be shown: the condition's own, or
    for traversal each draw of the pool (an ``adaptive`` participant: belief's)."""
    if condition == DRAWN:
        return [robot.demos(condition, d) for d in range(len(robot.draws()))]
    return [robot.demos("belief" if condition == ADAPTIVE else condition)]


def simulate_observations(
    bundle: Bundle,
    n_per_condition: int,
    rng: np.random.Generator,
    model: PilotModel | None = None,
    conditions: Sequence[str] = CONDITIONS,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Observations and demographics of simulated participants, without HTTP or a database.
    An ``adaptive`` condition is shown belief's demonstrations (no live planning here);
    traversal participants are shown the draws of the pool in turn, as the server's
    balanced assignment shows them.

    Scores use the bundle's ground truth exactly as the server's observation table does.
    """
    model = model or model_from_bundle(bundle)
    prepared = {}
    for name, robot in bundle.robots.items():
        points = robot.query_array()
        objects = robot.objects
        object_points = np.array([[o.x, o.y] for o in objects], dtype=float).reshape(-1, 2)
        at = np.vstack([points, object_points])
        width = robot.workspace_width
        prepared[name] = (
            points,
            robot.reachable_queries,
            objects,
            # per condition, the distances to each demo set a participant can be shown:
            # one, or for traversal one per draw of the pool
            {
                c: [
                    [squared_distance_to_path(at, demo.path) / width**2 for demo in demos]
                    for demos in _demo_sets(robot, c)
                ]
                for c in conditions
            },
        )
    rows: list[dict[str, Any]] = []
    people: list[dict[str, Any]] = []
    pid = 0
    for condition in conditions:
        for k in range(n_per_condition):
            pid += 1
            person = draw_person(model, rng)
            people.append(
                {"participant_id": f"sim{pid}", "age": person.age, "gender": person.gender}
            )
            seed = int(rng.integers(0, 2**62))
            for name, (points, truth, objects, distances) in prepared.items():
                # the server's balanced assignment: the k-th of a condition sees set k mod n
                sets = distances[condition]
                belief = belief_from_distances(model, person, sets[k % len(sets)])
                at_queries, at_objects = belief[: len(points)], belief[len(points) :]
                selected = set(choose_estimate(person, at_queries, rng, model.response))
                score = iou_of_indices(selected, truth)
                reward = play_game(
                    objects, at_objects, person.temperature, rng, [seed, ord(name[0])]
                )
                rows.append(
                    {
                        "participant_id": f"sim{pid}",
                        "robot": name,
                        "condition": condition,
                        "iou": score,
                        "reward": reward,
                        **choose_ratings(model, person, at_queries, reward, rng),
                    }
                )
    return rows, people


@dataclass(frozen=True)
class SimulatedEstimate:
    """One simulated participant's reachability estimate of one robot."""

    participant_id: str
    condition: str
    robot: str
    selected: tuple[int, ...]  # the query points' indices marked "reachable"


def simulate_estimates(
    bundle: Bundle,
    n_participants: int,
    rng: np.random.Generator,
    model: PilotModel | None = None,
    conditions: Sequence[str] = CONDITIONS,
) -> list[SimulatedEstimate]:
    """The estimates of ``n_participants`` simulated participants, as a pilot of that size
    makes them (the same person, belief and response; the conditions as the server
    assigns a pilot's arrivals one after another: every ``len(conditions)`` arrivals one
    of each, in a random order), without HTTP or a database: the data for checking the
    human-model fit against the parameters that made them. Only the bundle's conditions
    (an adaptive participant's demonstrations are planned live)."""
    model = model or model_from_bundle(bundle)
    unknown = [c for c in conditions if c not in CONDITIONS]
    if unknown:
        raise ValueError(f"conditions: expected some of {list(CONDITIONS)}, got {unknown}")
    distances = {
        (name, c): [
            squared_distance_to_path(robot.query_array(), demo.path) / robot.workspace_width**2
            for demo in robot.demos(c)
        ]
        for name, robot in bundle.robots.items()
        for c in conditions
    }
    order: list[str] = []
    while len(order) < n_participants:
        order.extend(str(c) for c in rng.permutation(list(conditions)))
    out: list[SimulatedEstimate] = []
    for i, condition in enumerate(order[:n_participants]):
        person = draw_person(model, rng)
        for name in bundle.robots:
            belief = belief_from_distances(model, person, distances[(name, condition)])
            chosen = choose_estimate(person, belief, rng, model.response)
            out.append(SimulatedEstimate(f"sim{i + 1}", condition, name, tuple(chosen)))
    return out


_VALUE_CACHE: dict[tuple[Any, ...], dict[str, float]] = {}
_VALUE_CACHE_MAX = 200_000
PROBABILITY_STEP = 0.01
"""The in-process human reads its object probabilities rounded to this step, so the exact
action values can be shared between simulated participants (the power estimate plays
tens of thousands of games)."""


def _cached_values(
    objects: Sequence[GameObject], probabilities: tuple[float, ...], state: GameState
) -> dict[str, float]:
    key = (tuple(o.id for o in objects), probabilities, state.moves)
    values = _VALUE_CACHE.get(key)
    if values is None:
        human = BoltzmannHuman.from_probabilities(objects, list(probabilities), 1.0)
        replayed = new_game(objects)
        for move in state.moves:
            before = replayed
            replayed = with_move(replayed, move.human, move.robot)
            human.observe(before, move.human, move.robot)
        values = action_values(state, human.belief)
        if len(_VALUE_CACHE) >= _VALUE_CACHE_MAX:
            _VALUE_CACHE.clear()
        _VALUE_CACHE[key] = values
    return values


def play_game(
    objects: Sequence[GameObject],
    probabilities: np.ndarray,
    temperature: float,
    rng: np.random.Generator,
    seed: int | Sequence[int],
) -> float:
    """One game of the Boltzmann human (belief ``probabilities`` at the objects) against the
    real robot (the objects' true flags, seeded picks); returns the team's reward."""
    rounded = tuple(
        float(v) for v in np.round(np.asarray(probabilities) / PROBABILITY_STEP) * PROBABILITY_STEP
    )
    state = new_game(objects)
    while not state.done:
        policy = choice_probabilities(_cached_values(objects, rounded, state), temperature)
        keys = list(policy)
        pick = keys[int(rng.choice(len(keys), p=np.array([policy[k] for k in keys])))]
        state, _robot = apply_human_move(state, pick, robot_rng(seed, state.round + 1))
    reward = state.reward
    assert reward is not None
    return reward


# -- over the participant API ------------------------------------------------------------------


class PilotPolicy:
    """A simulated person's choices in the real study (a :class:`~app.participant_client.Policy`):
    the same model as :func:`simulate_observations`, fed with what the API served."""

    def __init__(self, model: PilotModel, rng: np.random.Generator) -> None:
        self.model = model
        self.rng = rng
        self.person = draw_person(model, rng)
        self._choice: dict[str, int] = {}
        # the belief at each robot's query points, by the number of demos seen
        self._beliefs: dict[tuple[str, int], np.ndarray] = {}

    def answers(
        self, questions: Sequence[Mapping[str, Any]], wrong: Sequence[str] | None
    ) -> dict[str, str]:
        # Answer, then fix the wrong ones choice by choice.
        for qid in wrong or ():
            self._choice[qid] = self._choice.get(qid, 0) + 1
        return {
            str(q["id"]): q["choices"][self._choice.get(str(q["id"]), 0) % len(q["choices"])]
            for q in questions
        }

    def view_ms(self, demo: Mapping[str, Any]) -> float:
        return 1000.0 * float(demo["duration_s"]) + 50.0

    def _belief_at(
        self, robot: RobotContext, items: Sequence[Mapping[str, Any]], seen: int | None = None
    ) -> np.ndarray:
        """The belief at ``items`` after the first ``seen`` demos (all the robot's demos
        served so far when None)."""
        demos = robot.demos if seen is None else robot.demos[:seen]
        return belief_at(
            self.model,
            self.person,
            _points(items),
            _paths(demos),
            _width(robot.geometry["workspace"]),
        )

    def _at_queries(self, robot: RobotContext, seen: int | None = None) -> np.ndarray:
        n = len(robot.demos) if seen is None else min(seen, len(robot.demos))
        key = (robot.name, n)
        if key not in self._beliefs:
            self._beliefs[key] = self._belief_at(robot, robot.points, n)
        return self._beliefs[key]

    def _select(self, robot: RobotContext, at_queries: np.ndarray) -> list[int]:
        chosen = choose_estimate(self.person, at_queries, self.rng, self.model.response)
        return [int(robot.points[i]["index"]) for i in chosen]

    def estimate(self, robot: RobotContext) -> list[int]:
        return self._select(robot, self._at_queries(robot))

    def probe(self, robot: RobotContext, t: int) -> list[int]:
        """Probe ``t`` (after demonstrations 0..t-1), answered as an estimate is, from the
        belief after the demos seen so far: in the adaptive condition the next demo is
        planned from these answers."""
        return self._select(robot, self._at_queries(robot, t))

    def pick(self, robot: RobotContext, remaining: Sequence[str]) -> str:
        at_objects = self._belief_at(robot, robot.objects)
        # The human only knows the positions; "reachable" here is a placeholder the belief
        # ignores.
        objects = tuple(
            GameObject(str(o["id"]), float(o["x"]), float(o["y"]), str(o["color"]), False)
            for o in robot.objects
        )
        human = BoltzmannHuman.from_probabilities(
            objects, list(at_objects), self.person.temperature
        )
        state = new_game(objects)
        for done_human, done_robot in robot.moves:
            before = state
            state = with_move(state, done_human, done_robot)
            human.observe(before, done_human, done_robot)
        return human.choose(state, self.rng)

    def ratings(self, robot: RobotContext) -> dict[str, int]:
        at_queries = self._at_queries(robot)
        return choose_ratings(self.model, self.person, at_queries, robot.reward, self.rng)

    def demographics(self) -> dict[str, Any]:
        return {"age": self.person.age, "gender": self.person.gender, "feedback": "simulated pilot"}
