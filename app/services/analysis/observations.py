"""The observation table: one row per participant x robot, scored on the server.

IoU comes from the stored estimate rows and the stimulus set's ground-truth query
flags; reward from the stored game moves under the rules of :mod:`planner.game`.
Nothing the browser sent as a score is ever read. The heavy part (the estimate rows,
36 per participant and robot) is aggregated in SQL, so 10,000 participants are a few
queries, not a million ORM objects.
"""

from __future__ import annotations

import threading
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import TYPE_CHECKING, Any, NamedTuple

from sqlalchemy import Select, and_, case, func, literal, or_, select
from sqlalchemy.orm import Session

from app.db import database_key
from app.models import Demographics, Estimate, Event, GameMove, Participant, Rating, StimulusSet
from app.services.study.stimuli import get_bundle
from app.services.study.study_config import stored_study_config
from app.vocabulary import LIKERT_ITEMS
from planner.game import GameObject, from_moves
from planner.metrics import iou_from_counts
from planner.stimuli import RobotStimuli

if TYPE_CHECKING:
    from app.services.analysis.analysis import Unit


def ground_truth(
    session: Session, stimulus_set_ids: Iterable[int]
) -> dict[int, dict[str, RobotStimuli]]:
    """Each stimulus set's robots (their ground truth included), per set id; each stored
    bundle is parsed once per process (:func:`app.services.study.stimuli.get_bundle`)."""
    return {set_id: get_bundle(session, set_id).robots for set_id in sorted(set(stimulus_set_ids))}


def game_reward(
    objects: Sequence[GameObject], moves: Iterable[tuple[str, str | None]]
) -> float | None:
    """The team's reward once the stored moves clear the table (planner.game's rule), else None."""
    return from_moves(objects, moves).reward


# -- which participants ----------------------------------------------------------------------


@dataclass(frozen=True)
class Selection:
    """Which participants an analysis or export covers."""

    mode: str = "live"
    include_partial: bool = False
    include_excluded: bool = False

    def where(self) -> list[Any]:
        clauses: list[Any] = [Participant.mode == self.mode]
        if not self.include_partial:
            clauses.append(Participant.status == "completed")
        if not self.include_excluded:
            clauses.append(Participant.excluded.is_(False))
        return clauses


def effective_status(
    participant_status: str,
    last_seen_at: datetime | None,
    abandon_after_minutes: float,
    now: datetime | None = None,
) -> str:
    """``abandoned`` for an active participant silent for longer than the setting."""
    if participant_status != "active" or last_seen_at is None:
        return participant_status
    now = now or datetime.now(UTC)
    if now - last_seen_at > timedelta(minutes=abandon_after_minutes):
        return "abandoned"
    return "active"


# -- the table -------------------------------------------------------------------------------

OBSERVATION_COLUMNS = (
    "participant_id",
    "robot",
    "robot_position",
    "condition",
    "stimulus_set_id",
    "draw",
    "mode",
    "status",
    "excluded",
    "iou",
    "n_selected",
    "n_correct",
    "reward",
    "rounds",
    *LIKERT_ITEMS,
)


def selected_participants(session: Session, selection: Selection) -> list[Any]:
    """The selection's participants (rows with ``id``, ``public_id``, ``condition``, ``mode``,
    ``status``, ``excluded``, ``robot_order``, ``stimulus_set_id``, ``draws``), by id."""
    return _participants(session, selection)


def _participants(session: Session, selection: Selection) -> list[Any]:
    query: Select[Any] = select(
        Participant.id,
        Participant.public_id,
        Participant.condition,
        Participant.mode,
        Participant.status,
        Participant.excluded,
        Participant.robot_order,
        Participant.stimulus_set_id,
        Participant.draws,
    ).where(and_(*selection.where()))
    return list(session.execute(query.order_by(Participant.id)).all())


class RobotAnswers(NamedTuple):
    """One participant's stored answers about one robot, reduced to what scoring needs."""

    n_selected: int | None  # None: no estimate stored
    n_hit: int | None
    moves: tuple[tuple[str, str | None], ...]
    ratings: tuple[int | None, ...]  # in LIKERT_ITEMS' order


# A completed participant's answers never change (a changed answer is refused), so they
# are read from the database once per process; the key is the unguessable public id.
_answers_cache: dict[str, dict[str, RobotAnswers]] = {}
_answers_lock = threading.Lock()
ANSWERS_CACHE_MAX = 500_000
IN_CHUNK = 500
NO_RATINGS: tuple[int | None, ...] = (None,) * len(LIKERT_ITEMS)


def _load_answers(
    session: Session,
    people: Sequence[Any],
    truth: Mapping[int, Mapping[str, RobotStimuli]],
    total_participants: int,
) -> dict[int, dict[str, RobotAnswers]]:
    """Answers of ``people`` (rows of :func:`_participants`) per participant id and robot."""
    ids = {p.id for p in people}
    connection = session.connection()  # Core rows: no ORM loading for the bulk answers
    # One pass over each answer table beats an index lookup when the participants are most
    # of the study; a few (a pilot among live data, new ones after a cached run) are looked
    # up by id.
    chunks: list[list[int] | None]
    if 4 * len(ids) < total_participants:
        ordered = sorted(ids)
        chunks = [ordered[i : i + IN_CHUNK] for i in range(0, len(ordered), IN_CHUNK)]
    else:
        chunks = [None]

    def run(query: Any, table: Any) -> Iterable[Any]:
        for chunk in chunks:
            q = query if chunk is None else query.where(table.participant_id.in_(chunk))
            rows = connection.execute(q).all()  # fetchall: far faster than row by row
            yield from (row for row in rows if row[0] in ids)

    by_set: dict[int, set[int]] = defaultdict(set)
    for p in people:
        by_set[p.stimulus_set_id].add(p.id)
    counts: dict[tuple[int, str], tuple[int, int]] = {}
    for set_id, robots in truth.items():
        correct = [
            and_(Estimate.robot == robot, Estimate.query_index.in_(sorted(rt.reachable_queries)))
            for robot, rt in robots.items()
            if rt.reachable_queries
        ]
        hit: Any = literal(0)
        if correct:
            hit = case((and_(Estimate.selected.is_(True), or_(*correct)), 1), else_=0)
        query = select(
            Estimate.participant_id,
            Estimate.robot,
            func.sum(case((Estimate.selected.is_(True), 1), else_=0)),
            func.sum(hit),
        ).group_by(Estimate.participant_id, Estimate.robot)
        members = by_set.get(set_id, set())
        for pid, robot, n_selected, n_hit in run(query, Estimate):
            if pid in members:
                counts[(pid, robot)] = (int(n_selected or 0), int(n_hit or 0))

    moves: dict[tuple[int, str], list[tuple[str, str | None]]] = defaultdict(list)
    move_query = select(
        GameMove.participant_id, GameMove.robot, GameMove.human_object, GameMove.robot_object
    ).order_by(GameMove.participant_id, GameMove.robot, GameMove.round)
    for pid, robot, human, robot_object in run(move_query, GameMove):
        moves[(pid, robot)].append((human, robot_object))

    # One row per participant and robot: the items pivoted in SQL (4x fewer rows).
    ratings: dict[tuple[int, str], tuple[int | None, ...]] = {}
    rating_query = select(
        Rating.participant_id,
        Rating.robot,
        *(func.max(case((Rating.item == item, Rating.value))) for item in LIKERT_ITEMS),
    ).group_by(Rating.participant_id, Rating.robot)
    for pid, robot, *values in run(rating_query, Rating):
        ratings[(pid, robot)] = tuple(None if v is None else int(v) for v in values)

    out: dict[int, dict[str, RobotAnswers]] = {}
    for p in people:
        per_robot = {}
        for robot in p.robot_order or []:
            key = (p.id, robot)
            n_selected, n_hit = counts.get(key, (None, None))
            per_robot[robot] = RobotAnswers(
                n_selected=n_selected,
                n_hit=n_hit,
                moves=tuple(moves.get(key, ())),
                ratings=ratings.get(key, NO_RATINGS),
            )
        out[p.id] = per_robot
    return out


def forget(public_id: str) -> None:
    """Drop a participant's cached answers (they were deleted)."""
    with _answers_lock:
        _answers_cache.pop(public_id, None)


def answers_of(
    session: Session, people: Sequence[Any], truth: Mapping[int, Mapping[str, RobotStimuli]]
) -> dict[int, dict[str, RobotAnswers]]:
    """The stored answers of ``people`` (rows with ``id``, ``public_id``, ``status``,
    ``stimulus_set_id`` and ``robot_order``) per participant id and robot: a few queries
    for all of them, and a completed participant's read once per process."""
    with _answers_lock:
        cached = {
            p.id: _answers_cache[p.public_id] for p in people if p.public_id in _answers_cache
        }
    missing = [p for p in people if p.id not in cached]
    answers = dict(cached)
    if missing:
        total = int(session.execute(select(func.count()).select_from(Participant)).scalar_one())
        loaded = _load_answers(session, missing, truth, total)
        answers.update(loaded)
        with _answers_lock:
            if len(_answers_cache) > ANSWERS_CACHE_MAX:
                _answers_cache.clear()
            for p in missing:
                if p.status == "completed":
                    _answers_cache[p.public_id] = loaded[p.id]
    return answers


def observations(session: Session, selection: Selection | None = None) -> list[dict[str, Any]]:
    """One dict per participant x robot of the selection (keys: OBSERVATION_COLUMNS)."""
    selection = selection or Selection()
    people = _participants(session, selection)
    if not people:
        return []
    truth = ground_truth(session, {p.stimulus_set_id for p in people})
    answers = answers_of(session, people, truth)

    rewards: dict[tuple[Any, ...], float | None] = {}
    rows = []
    for p in people:
        robots_truth = truth.get(p.stimulus_set_id, {})
        given = answers.get(p.id, {})
        for position, robot in enumerate(p.robot_order or []):
            known = robots_truth.get(robot)
            a = given.get(robot)
            score = n_correct = n_selected = None
            reward = None
            rounds = None
            rated = NO_RATINGS
            if a is not None and known is not None:
                if a.n_selected is not None and a.n_hit is not None:
                    n_selected, n_correct = a.n_selected, a.n_hit
                    score = iou_from_counts(n_correct, n_selected, len(known.reachable_queries))
                if a.moves:
                    key = (id(known), a.moves)
                    if key not in rewards:
                        rewards[key] = game_reward(known.objects, a.moves)
                    reward = rewards[key]
                    rounds = len(a.moves)
                rated = a.ratings
            row: dict[str, Any] = {
                "participant_id": p.public_id,
                "robot": robot,
                "robot_position": position + 1,
                "condition": p.condition,
                "stimulus_set_id": p.stimulus_set_id,
                "draw": None if p.draws is None else p.draws.get(robot),
                "mode": p.mode,
                "status": p.status,
                "excluded": bool(p.excluded),
                "iou": score,
                "n_selected": n_selected,
                "n_correct": n_correct,
                "reward": reward,
                "rounds": rounds,
                **dict(zip(LIKERT_ITEMS, rated, strict=True)),
            }
            rows.append(row)
    return rows


def demographics(session: Session, selection: Selection | None = None) -> list[dict[str, Any]]:
    selection = selection or Selection()
    query = (
        select(Participant.public_id, Demographics.age, Demographics.gender)
        .join(Participant, Participant.id == Demographics.participant_id)
        .where(and_(*selection.where()))
    )
    return [
        {"participant_id": pid, "age": age, "gender": gender}
        for pid, age, gender in session.execute(query)
    ]


# -- the analysis, memoised on the data's fingerprint ----------------------------------------

# (Process-wide, as _answers_cache: a memo keyed by what it was computed from, whichever
# app or command asks.)
_analysis_cache: dict[tuple[Any, ...], dict[str, Any]] = {}
_analysis_lock = threading.Lock()


def data_fingerprint(session: Session) -> tuple[Any, ...]:
    """Changes whenever an answer, a participant's status or exclusion, or an event changes:
    the database, the largest id of every answer table and the participants' counts and
    last activity (the database first: two databases can hold the same counts and ids)."""
    people = session.execute(
        select(
            func.count(),
            func.max(Participant.id),
            func.sum(case((Participant.excluded.is_(True), 1), else_=0)),
            func.sum(case((Participant.status == "completed", 1), else_=0)),
            func.sum(case((Participant.status == "abandoned", 1), else_=0)),
            func.max(Participant.last_seen_at),
        )
    ).one()
    tables = (Estimate, GameMove, Rating, Demographics, Event, StimulusSet)
    ids = [session.execute(select(func.max(t.id))).scalar_one() for t in tables]
    return (database_key(session), *people, *ids)


def analysis_report(
    session: Session, selection: Selection, unit: Unit = "pooled"
) -> dict[str, Any]:
    """The analysis of the selection with the selection it covers, as the researcher's
    API and the analysis page both answer it; ``unit`` as in
    :func:`app.services.analysis.analysis.analyse`."""
    result = dict(analysis(session, selection, unit))
    result["selection"] = {
        "mode": selection.mode,
        "include_partial": selection.include_partial,
        "excluded": "left out",
    }
    return result


def draw_report(session: Session, selection: Selection) -> dict[str, Any]:
    """Traversal grouped by draw (:func:`app.services.analysis.analysis.by_draw`) for the
    selection, each draw with its simulated figures from its stimulus set."""
    from app.services.analysis.analysis import by_draw

    rows = observations(session, selection)
    set_ids = {r["stimulus_set_id"] for r in rows if r["draw"] is not None}
    pools = {
        (set_id, name): [
            {
                "seed": d.seed,
                "simulated": None if d.simulated is None else d.simulated.to_json(),
                "percentile": d.percentile,
            }
            for d in robot.draws()
        ]
        for set_id, robots in ground_truth(session, set_ids).items()
        for name, robot in robots.items()
    }
    return by_draw(rows, pools)


def analysis(session: Session, selection: Selection, unit: Unit = "pooled") -> dict[str, Any]:
    """:func:`app.services.analysis.analysis.analyse` of the selection over the study's conditions,
    with the design it runs (section 9: the conditions and whether every condition has the
    probe steps, from the study config stored with it); recomputed only when the data or
    the design changed (the analysis page asks for it once, then once per figure)."""
    from app.services.analysis.analysis import analyse

    design = stored_study_config(session).design()
    conditions = tuple(design["conditions"])
    key = (selection, unit, conditions, design["probes"], data_fingerprint(session))
    with _analysis_lock:
        cached = _analysis_cache.get(key)
    if cached is not None:
        return cached
    result = analyse(
        observations(session, selection), demographics(session, selection), unit, conditions
    )
    result["design"] = design
    with _analysis_lock:
        if len(_analysis_cache) > 16:
            _analysis_cache.clear()
        _analysis_cache[key] = result
    return result
