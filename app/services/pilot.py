"""Pilot runs: simulated participants taking the whole study, so the researcher sees the
pipeline and the analysis before launching.

The simulated participant is the paper's simulated human with per-participant noise
(docs/analysis.md, "Pilot model"):

- belief: :mod:`planner.belief` (the one model of the project) after the condition's
  demonstrations, evaluated at the query points and the game's objects, with the
  participant's own ``gamma = gamma0 * exp(N(0, gamma_sd))``;
- estimate: ``{x : b(x) > 0.5}`` (as in the simulation), each point then flipped
  with the participant's lapse rate ``~ U(0, lapse_max)``;
- game: :class:`planner.human.BoltzmannHuman` over ``b`` at the objects, with the
  participant's temperature ``T0 * exp(N(0, temperature_sd))``;
- Likert ratings: ordinal from a latent score: ``1 + 6 * s + u + e``, rounded and
  clipped to 1..7, with ``u ~ N(0, bias_sd)`` the participant's response bias (the
  same for all items and robots) and ``e ~ N(0, noise_sd)`` per answer; ``s`` is the
  participant's confidence ``c = mean |2 b(x) - 1|`` over the query points for
  reachability and predictability, and ``(c + g) / 2`` for reliability and trust,
  where ``g = (reward + 2) / 4`` is how well the game went (0 for -2, 1 for +2).

:func:`run_http_pilot` drives the real HTTP API in mode ``debug`` (so the data never
mixes with live data); :func:`simulate_observations` computes the same answers in
process, without HTTP or a database, for the power estimate (:mod:`app.services.power`).
"""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import httpx
import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import write_transaction
from app.models import Event
from app.services.analysis import CONDITIONS, LIKERT_ITEMS
from planner.belief import BeliefModel, belief_after, squared_distance_to_path
from planner.game import (
    GameObject,
    GameState,
    Move,
    apply_human_move,
    new_game,
    objects_from_dicts,
    robot_rng,
)
from planner.human import (
    DEFAULT_TEMPERATURE,
    BoltzmannHuman,
    action_values,
    choice_probabilities,
)


@dataclass(frozen=True)
class PilotModel:
    belief: BeliefModel = field(default_factory=BeliefModel)
    gamma_sd: float = 0.5
    temperature: float = DEFAULT_TEMPERATURE
    temperature_sd: float = 0.5
    lapse_max: float = 0.15
    bias_sd: float = 0.7
    noise_sd: float = 0.9


def model_from_bundle(bundle: Mapping[str, Any] | None) -> PilotModel:
    """The pilot model with the belief and human parameters the bundle was planned with
    (``hyperparameters.belief``, ``hyperparameters.human.temperature``), else the defaults."""
    if not bundle:
        return PilotModel()
    hyper = bundle.get("hyperparameters", {}) or {}
    belief = hyper.get("belief", {}) or {}
    fields = {k: float(belief[k]) for k in ("gamma", "d0", "weight", "prior") if k in belief}
    temperature = (hyper.get("human", {}) or {}).get("temperature", DEFAULT_TEMPERATURE)
    return PilotModel(belief=BeliefModel(**fields), temperature=float(temperature))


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
    return SimulatedPerson(
        gamma=float(model.belief.gamma * np.exp(rng.normal(0.0, model.gamma_sd))),
        temperature=float(model.temperature * np.exp(rng.normal(0.0, model.temperature_sd))),
        lapse=float(rng.uniform(0.0, model.lapse_max)),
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
    belief_model = BeliefModel(
        gamma=person.gamma,
        d0=model.belief.d0,
        weight=model.belief.weight,
        prior=model.belief.prior,
    )
    return belief_after(belief_model, points, list(paths), workspace_width)


def belief_from_distances(
    model: PilotModel, person: SimulatedPerson, distances: Sequence[np.ndarray]
) -> np.ndarray:
    """:func:`planner.belief.belief_after` from precomputed normalised squared distances
    (one (M,) array per demo), the same update formula (tested equal), for the power runs:
    the distances do not depend on the participant, only gamma does."""
    m = model.belief
    b = np.full(distances[0].shape if distances else (0,), m.prior)
    for d in distances:
        ratio = m.weight * np.exp(-person.gamma * (d - m.d0)) + (1.0 - m.weight)
        num = b * ratio
        b = num / (num + (1.0 - b))
    return b


def choose_estimate(
    person: SimulatedPerson, belief: np.ndarray, rng: np.random.Generator
) -> list[int]:
    selected = belief > 0.5
    flips = rng.random(selected.shape) < person.lapse
    return [int(i) for i in np.flatnonzero(selected ^ flips)]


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


def simulate_observations(
    bundle: Mapping[str, Any],
    n_per_condition: int,
    rng: np.random.Generator,
    model: PilotModel | None = None,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Observations and demographics of simulated participants, without HTTP or a database.

    Scores use the bundle's ground truth exactly as the server's observation table does.
    """
    model = model or model_from_bundle(bundle)
    robots = bundle["robots"]
    prepared = {}
    for name, robot in robots.items():
        points = _points(robot["query_points"])
        objects = objects_from_dicts(robot["objects"])
        object_points = _points([o.to_dict() for o in objects])
        width = _width(robot["workspace"])
        prepared[name] = (
            points,
            {int(p["index"]) for p in robot["query_points"] if p.get("reachable")},
            objects,
            {
                c: [
                    squared_distance_to_path(np.vstack([points, object_points]), path) / width**2
                    for path in _paths(robot["conditions"][c]["demos"])
                ]
                for c in CONDITIONS
            },
        )
    rows: list[dict[str, Any]] = []
    people: list[dict[str, Any]] = []
    pid = 0
    for condition in CONDITIONS:
        for _ in range(n_per_condition):
            pid += 1
            person = draw_person(model, rng)
            people.append(
                {"participant_id": f"sim{pid}", "age": person.age, "gender": person.gender}
            )
            seed = int(rng.integers(0, 2**62))
            for name, (points, truth, objects, distances) in prepared.items():
                belief = belief_from_distances(model, person, distances[condition])
                at_queries, at_objects = belief[: len(points)], belief[len(points) :]
                selected = set(choose_estimate(person, at_queries, rng))
                score = 0.0 if not selected else len(selected & truth) / len(selected | truth)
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
            replayed = _advance(replayed, move.human, move.robot)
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


# -- over HTTP -------------------------------------------------------------------------------


class PilotError(RuntimeError):
    pass


def _check(response: httpx.Response, what: str) -> Any:
    if response.status_code >= 400:
        raise PilotError(f"{what}: HTTP {response.status_code} {response.text[:300]}")
    if response.status_code == 204 or not response.content:
        return None
    return response.json()


def run_participant(
    client: httpx.Client,
    rng: np.random.Generator,
    model: PilotModel,
    label: str = "pilot",
    debug_link: str | None = None,
) -> dict[str, Any]:
    """One simulated participant through the participant API in mode debug (a production
    server grants that mode only with a signed ``debug_link``)."""
    person = draw_person(model, rng)
    worker = f"{label}-{uuid.uuid4().hex[:12]}"
    session = _check(
        client.post(
            "/api/sessions",
            json={
                "worker_id": worker,
                "assignment_id": f"{worker}-a",
                "hit_id": label,
                "source": "direct",
                "mode": "debug",
                "consent": True,
                **({"debug_link": debug_link} if debug_link else {}),
            },
        ),
        "POST /api/sessions",
    )
    headers = {"Authorization": f"Bearer {session['token']}"}

    # The comprehension check: answer, then fix the wrong ones choice by choice.
    questions = _check(client.get("/api/instructions", headers=headers), "GET /api/instructions")
    choice = {q["id"]: 0 for q in questions["questions"]}
    by_id = {q["id"]: q for q in questions["questions"]}
    for _attempt in range(50):
        answers = {
            qid: by_id[qid]["choices"][k % len(by_id[qid]["choices"])] for qid, k in choice.items()
        }
        result = _check(
            client.post("/api/instructions", json={"answers": answers}, headers=headers),
            "POST /api/instructions",
        )
        if result["passed"]:
            break
        for qid in result["wrong"]:
            choice[qid] += 1
    else:
        raise PilotError("the comprehension check never passed")

    for robot in session["robot_order"]:
        base = f"/api/robots/{robot}"
        demos = _check(client.get(f"{base}/demonstrations", headers=headers), "demonstrations")
        for demo in demos["demos"]:
            _check(
                client.post(
                    f"{base}/views",
                    json={
                        "demo_index": demo["index"],
                        "duration_ms": 1000 * demo["duration_s"] + 50,
                    },
                    headers=headers,
                ),
                "views",
            )
        queries = _check(client.get(f"{base}/queries", headers=headers), "queries")["points"]
        game = _check(client.get(f"{base}/game", headers=headers), "game")
        points = _points(queries)
        object_points = _points(game["objects"])
        belief = belief_at(
            model,
            person,
            np.vstack([points, object_points]),
            _paths(demos["demos"]),
            _width(demos["robot"]["workspace"]),
        )
        at_queries, at_objects = belief[: len(points)], belief[len(points) :]
        selected = [int(queries[i]["index"]) for i in choose_estimate(person, at_queries, rng)]
        _check(
            client.post(f"{base}/estimate", json={"selected": selected}, headers=headers),
            "estimate",
        )
        # The human only knows the positions; "reachable" here is a placeholder the belief ignores.
        objects = tuple(
            GameObject(str(o["id"]), float(o["x"]), float(o["y"]), str(o["color"]), False)
            for o in game["objects"]
        )
        human = BoltzmannHuman.from_probabilities(objects, list(at_objects), person.temperature)
        state = new_game(objects)
        reward = None
        while True:
            pick = human.choose(state, rng)
            answer = _check(
                client.post(f"{base}/game/moves", json={"object_id": pick}, headers=headers),
                "game move",
            )
            before = state
            state = _advance(state, pick, answer["robot"])
            human.observe(before, pick, answer["robot"])
            if answer["done"]:
                reward = answer["reward"]
                break
        _check(
            client.post(
                f"{base}/survey",
                json={"ratings": choose_ratings(model, person, at_queries, reward, rng)},
                headers=headers,
            ),
            "survey",
        )
    _check(
        client.post(
            "/api/demographics",
            json={"age": person.age, "gender": person.gender, "feedback": "simulated pilot"},
            headers=headers,
        ),
        "demographics",
    )
    done = _check(client.post("/api/complete", headers=headers), "complete")
    return {"participant_id": session["participant_id"], "condition": session["condition"], **done}


def _advance(state: GameState, human: str, robot: str | None) -> GameState:
    remaining = tuple(i for i in state.remaining if i not in (human, robot))
    moves = (*state.moves, Move(round=state.round + 1, human=human, robot=robot))
    return GameState(objects=state.objects, remaining=remaining, moves=moves)


def run_http_pilot(
    base_url: str,
    n: int,
    seed: int | None = None,
    model: PilotModel | None = None,
    progress: Callable[[int, int], None] | None = None,
    client: httpx.Client | None = None,
    debug_link: str | None = None,
) -> dict[str, Any]:
    """``n`` simulated participants through the HTTP API at ``base_url``, in mode debug."""
    model = model or PilotModel()
    rng = np.random.default_rng(seed)
    started = time.perf_counter()
    done: list[dict[str, Any]] = []
    errors: list[str] = []
    own = client is None
    http = client or httpx.Client(base_url=base_url, timeout=30.0)
    try:
        for i in range(n):
            try:
                done.append(run_participant(http, rng, model, debug_link=debug_link))
            except (PilotError, httpx.HTTPError, KeyError, ValueError) as exc:
                errors.append(str(exc))
            if progress:
                progress(i + 1, n)
    finally:
        if own:
            http.close()
    return {
        "requested": n,
        "completed": len(done),
        "errors": errors[:20],
        "n_errors": len(errors),
        "seconds": time.perf_counter() - started,
        "seed": seed,
    }


class PilotRuns:
    """At most one pilot at a time, run in a background thread of the worker that was asked.

    Its state is a row of the ``event`` table (kind ``pilot_run``, no participant), so any
    worker, and any replica, answers the dashboard's status requests alike. A run whose
    worker died stops counting as running once it has made no progress for
    ``STALE_AFTER_S``.
    """

    KIND = "pilot_run"
    STALE_AFTER_S = 300.0

    def status(self, session: Session) -> dict[str, Any]:
        row = self._latest(session)
        session.commit()
        if row is None:
            return {"running": False}
        state = dict(row.data)
        if state.get("running") and time.time() - state.get("updated_at", 0) > self.STALE_AFTER_S:
            return {"running": False, "last": {**state, "stale": True}}
        return state

    def _latest(self, session: Session) -> Event | None:
        return session.scalars(
            select(Event)
            .where(Event.kind == self.KIND, Event.participant_id.is_(None))
            .order_by(Event.id.desc())
            .limit(1)
        ).first()

    def start(
        self,
        sessionmaker: Callable[[], Session],
        base_url: str,
        n: int,
        seed: int | None,
        model: PilotModel | None = None,
        debug_link: str | None = None,
    ) -> bool:
        now = time.time()
        with sessionmaker() as session:
            if self.status(session).get("running"):
                return False
            with write_transaction(session):
                # Checked again under the write lock: two clicks start one run.
                latest = self._latest(session)
                if (
                    latest is not None
                    and latest.data.get("running")
                    and now - latest.data.get("updated_at", 0) <= self.STALE_AFTER_S
                ):
                    return False
                state = {"running": True, "done": 0, "requested": n, "started_at": now}
                event = Event(kind=self.KIND, data={**state, "updated_at": now})
                session.add(event)
            run_id = event.id

        def save(data: dict[str, Any]) -> None:
            with sessionmaker() as session, write_transaction(session):
                row = session.get(Event, run_id)
                if row is not None:
                    row.data = {**data, "updated_at": time.time()}

        def progress(i: int, total: int) -> None:
            save({**state, "done": i})

        def work() -> None:
            try:
                result = run_http_pilot(
                    base_url, n, seed, model=model, progress=progress, debug_link=debug_link
                )
            except Exception as exc:  # the thread must report, never die silently
                result = {"requested": n, "completed": 0, "errors": [repr(exc)], "n_errors": 1}
            save({"running": False, "last": result})

        threading.Thread(target=work, name="calib-pilot", daemon=True).start()
        return True


RUNS = PilotRuns()


# -- command line (python -m app pilot | power) ----------------------------------------------


def add_commands(sub: Any) -> None:
    """Register ``pilot`` and ``power`` on ``python -m app``'s subparsers."""
    import os

    pilot = sub.add_parser(
        "pilot", help="run N simulated participants through the HTTP API in mode debug"
    )
    pilot.add_argument("--n", type=int, default=30, help="simulated participants (default 30)")
    pilot.add_argument("--seed", type=int, default=None)
    pilot.add_argument(
        "--base-url",
        default=None,
        help="a running server (default: the app in process, on the configured database)",
    )
    pilot.set_defaults(func=_cmd_pilot)

    power = sub.add_parser("power", help="power of each test at N per condition, by simulation")
    power.add_argument("--n-per-condition", type=int, default=None, help="default: the target")
    power.add_argument("--runs", type=int, default=200)
    power.add_argument("--alpha", type=float, default=0.05)
    power.add_argument("--seed", type=int, default=0)
    power.add_argument("--bundle", default=os.environ.get("CALIB_STIMULI"), help="bundle JSON")
    power.set_defaults(func=_cmd_power)


def _cmd_pilot(args: Any) -> int:
    import json

    from app.__main__ import _load_settings
    from app.services.stimuli import StimulusError, load_bundle

    settings = _load_settings()
    try:  # the belief and human parameters the stimuli were planned with, if at hand
        model = model_from_bundle(load_bundle(settings.resolved_stimuli))
    except StimulusError:
        model = PilotModel()
    from app.services.debug_links import make_debug_token

    if args.base_url:
        # The server's own secret key signs the pilot's debug link, so a pilot against a
        # production server needs the same CALIB_SECRET_KEY as the server.
        link = make_debug_token(settings.secret_key, 24) if settings.secret_key else None
        result = run_http_pilot(args.base_url, args.n, args.seed, model=model, debug_link=link)
    else:
        from fastapi.testclient import TestClient

        from app.__main__ import _prepare_study
        from app.config import ensure_development_secrets
        from app.main import create_app
        from app.migrate import upgrade

        ensure_development_secrets(settings)
        upgrade(settings.resolved_database_url)
        _prepare_study(settings)
        with TestClient(create_app(settings)) as client:
            link = make_debug_token(settings.secret_key, 24)
            result = run_http_pilot(
                "", args.n, args.seed, model=model, client=client, debug_link=link
            )
    print(json.dumps(result, indent=2))
    return 0 if result["n_errors"] == 0 else 1


def _cmd_power(args: Any) -> int:
    import json
    from pathlib import Path

    from sqlalchemy.orm import Session

    from app.__main__ import _load_settings
    from app.db import build_engine
    from app.services.dashboard import get_study
    from app.services.power import estimate_power
    from app.services.stimuli import load_bundle

    settings = _load_settings()
    bundle = load_bundle(Path(args.bundle) if args.bundle else settings.resolved_stimuli)
    n = args.n_per_condition
    if n is None:
        engine = build_engine(settings.resolved_database_url)
        with Session(engine) as session:
            n = get_study(session).target_per_condition
        engine.dispose()
        if n is None:
            raise SystemExit("calib: no target N per condition is set; pass --n-per-condition")
    result = estimate_power(bundle, n, runs=args.runs, alpha=args.alpha, seed=args.seed)
    print(json.dumps(result, indent=2))
    return 0
