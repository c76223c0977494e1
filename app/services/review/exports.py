"""Tidy exports: every table as CSV and JSON (one row per observation), and one zip archive
of everything with a data dictionary.

Worker and assignment IDs are pseudonymised (HMAC-SHA256 under ``CALIB_SECRET_KEY``,
truncated to 16 hex digits: stable across exports, not reversible without the key)
unless the researcher asks for ``identify``. CSV: a header row, empty cells for
missing values, ``TRUE``/``FALSE`` booleans, ISO 8601 UTC times, nested data as a
JSON string; pandas' ``read_csv`` and R's ``read.csv`` read it as is. A text cell that
starts with ``=``, ``+``, ``-``, ``@``, a tab or a carriage return gets a leading ``'``
(a spreadsheet would run it as a formula: participants type some of these texts);
numbers are written as they are. JSON: a list of records
(``pandas.read_json(..., orient="records")``), the text exactly as stored.
"""

from __future__ import annotations

import csv
import hashlib
import hmac
import io
import json
import tempfile
import zipfile
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from decimal import Decimal
from itertools import groupby
from typing import IO, Any

from sqlalchemy import and_, literal, select
from sqlalchemy.orm import Session

from app.models import (
    Demographics,
    DemoView,
    Estimate,
    Event,
    GameMove,
    Participant,
    PlannedDemo,
    Probe,
    Rating,
    Review,
    StimulusSet,
    Study,
)
from app.services.analysis.observations import Selection, ground_truth, observations
from app.services.review.quality import FLAGS, assess, min_minutes, step_times
from app.services.review.review import bonus_rule
from app.services.study.study_config import stored_study_config
from app.vocabulary import CONDITIONS, LIKERT_STATEMENTS, STUDY_ID
from planner.game import OBJECT_REWARD, ROUND_PENALTY

PSEUDONYM_HEX = 16


@dataclass(frozen=True)
class Column:
    name: str
    type: str  # string | integer | number | boolean | datetime | json
    description: str


def _c(name: str, type_: str, description: str) -> Column:
    return Column(name, type_, description)


def condition_text(conditions: Sequence[str]) -> str:
    """The condition columns' description: the study's conditions, by name."""
    names = list(conditions)
    listed = names[0] if len(names) == 1 else ", ".join(names[:-1]) + " or " + names[-1]
    return f"{listed} (between subjects)"


PID = _c("participant_id", "string", "the participant's public id (never the worker id)")
ROBOT = _c("robot", "string", "robot name: A, B (planar arms) or C (PR2)")
# The condition columns name the study's own conditions (:func:`dictionary`).
CONDITION = _c("condition", "string", condition_text(CONDITIONS))
STEP_INDEX = (
    "0 (instructions) to the participant's last, done: 14 in the paper's design, "
    "14 + 2 x probe_steps x robots with probe steps (32 for an adaptive participant with "
    "4 demonstrations a robot)"
)
DRAW = _c(
    "draw",
    "integer",
    "the traversal draw of this robot the participant saw: an index into the stimulus set's "
    "traversal pool, from 0 (its seed and simulated figures are on the dashboard's stimuli "
    "page); empty for the other conditions",
)

DICTIONARY: dict[str, tuple[str, tuple[Column, ...]]] = {
    "participants": (
        "one row per participant",
        (
            PID,
            _c("worker", "string", "worker id, pseudonymised unless identify=true"),
            _c("assignment", "string", "assignment id, pseudonymised unless identify=true"),
            _c("hit_id", "string", "HIT id (MTurk) or study id (Prolific)"),
            _c("source", "string", "mturk, prolific or direct"),
            _c("mode", "string", "live, sandbox or debug (pilot)"),
            CONDITION,
            _c(
                "probe_steps",
                "integer",
                "probe steps per robot: 0 in the paper's design; T - 1 for the adaptive "
                "condition, or for every condition of a study run with probes on",
            ),
            _c(
                "robot_order",
                "string",
                "the robots in the order the participant met them, e.g. BAC",
            ),
            _c(
                "draw",
                "json",
                "traversal: the draw of each robot's traversal pool the participant saw, e.g. "
                '{"A": 3, "B": 0, "C": 5} (indices from 0, as in the estimates table\'s draw); '
                "empty for the other conditions",
            ),
            _c("status", "string", "active, completed or abandoned, as stored"),
            _c(
                "slot_freed",
                "string",
                "why the run gave up its condition slot before completing: RETURNED or "
                "TIMED-OUT (the participant's Prolific submission was returned or timed out "
                "there), SCREENED-OUT (the comprehension check failed as often as the study "
                "accepts); empty otherwise",
            ),
            _c("excluded", "boolean", "excluded from the analysis by the researcher"),
            _c("exclusion_reason", "string", "the researcher's reason, when excluded"),
            _c("step_index", "integer", f"the step reached, {STEP_INDEX}"),
            _c("stimulus_set_id", "integer", "the stimulus set the participant saw"),
            _c("consent_at", "datetime", "consent time (UTC)"),
            _c("last_seen_at", "datetime", "time of the last request (UTC)"),
            _c("completed_at", "datetime", "completion time (UTC), empty if not completed"),
            _c(
                "duration_minutes",
                "number",
                "completed_at - consent_at in minutes, empty if not completed: an alias of "
                "minutes for completed participants, kept for scripts written against earlier "
                "exports (use minutes)",
            ),
            _c(
                "minutes",
                "number",
                "consent to completion, or to the last request if not completed, in minutes",
            ),
            _c(
                "flags",
                "string",
                "quality flags that fired, separated by ';' (empty: none); they inform, nothing "
                "is excluded by them: "
                + "; ".join(f"{name}: {meaning}" for name, meaning in FLAGS.items()),
            ),
            _c(
                "completion_code",
                "string",
                "the code the participant was given at the end (TEST-... for sandbox and debug "
                "runs), empty if not completed",
            ),
            _c(
                "review",
                "string",
                "the researcher's review: approve or reject, empty if not reviewed",
            ),
            _c("review_reason", "string", "the reason given with the review, if any"),
            _c(
                "bonus",
                "number",
                "the bonus of an approved participant, two decimals, in the study config's "
                "bonus.currency (0.00 for a rejection; empty if not reviewed)",
            ),
            _c("reviewed_at", "datetime", "when the review was last set (UTC)"),
        ),
    ),
    "observations": (
        "one row per participant x robot (the unit of analysis), scored on the server",
        (
            PID,
            ROBOT,
            _c("robot_position", "integer", "1, 2 or 3: when the participant met this robot"),
            CONDITION,
            _c("stimulus_set_id", "integer", "the stimulus set the participant saw"),
            DRAW,
            _c("mode", "string", "live, sandbox or debug"),
            _c("status", "string", "the participant's stored status"),
            _c("excluded", "boolean", "the participant is excluded"),
            _c(
                "iou", "number", "|S n R| / |S u R| over the query points; 0 for an empty selection"
            ),
            _c("n_selected", "integer", "query points the participant selected"),
            _c("n_correct", "integer", "selected query points that are truly reachable"),
            _c(
                "reward",
                "number",
                f"team reward {OBJECT_REWARD:g} * objects - {ROUND_PENALTY:g} * rounds, once "
                "the table is clear",
            ),
            _c("rounds", "integer", "game rounds played"),
            *(
                _c(item, "integer", f"Likert 1-7: {statement}")
                for item, statement in LIKERT_STATEMENTS.items()
            ),
        ),
    ),
    "estimates": (
        "one row per participant x robot x query point",
        (
            PID,
            ROBOT,
            DRAW,
            _c("query_index", "integer", "the query point's index in the stimulus set"),
            _c("x", "number", "query point x (m, workspace frame)"),
            _c("y", "number", "query point y (m)"),
            _c("selected", "boolean", "the participant marked the point reachable"),
            _c("reachable", "boolean", "ground truth: the robot can reach the point"),
            _c("correct", "boolean", "selected == reachable"),
            _c("created_at", "datetime", "when the estimate was stored (UTC)"),
        ),
    ),
    "probes": (
        "one row per participant x robot x probe x query point: the probes asked between "
        "demonstrations (probe t after demonstrations 0..t-1); empty in the paper's design",
        (
            PID,
            ROBOT,
            DRAW,
            _c("probe", "integer", "the probe's number t, from 1 (demonstration t follows it)"),
            _c("query_index", "integer", "the query point's index in the stimulus set"),
            _c("x", "number", "query point x (m, workspace frame)"),
            _c("y", "number", "query point y (m)"),
            _c("selected", "boolean", "the participant marked the point reachable"),
            _c("reachable", "boolean", "ground truth: the robot can reach the point"),
            _c("created_at", "datetime", "when the probe was stored (UTC)"),
        ),
    ),
    "planned_demos": (
        "one row per demonstration planned live for an adaptive participant (demo_index "
        "from 1; demonstration 0 is always the bundle's first belief demonstration)",
        (
            PID,
            ROBOT,
            _c("demo_index", "integer", "the demonstration's index, 1..T-1"),
            _c("status", "string", "planned, fallback, or pending (being planned)"),
            _c("fallback", "boolean", "the bundle's belief demonstration was served instead"),
            _c("reason", "string", "why it fell back (a failed solve, the budget, a check)"),
            _c("gamma", "number", "the fitted belief's gamma it was planned from"),
            _c("belief", "json", "the fitted belief: parameters, fixed values, answers, fit"),
            _c("pair", "json", "the (start, target) indices chosen, empty for a fallback"),
            _c("sigma", "number", "the fitted belief's calibration error after this demo"),
            _c("solver_status", "string", "Ipopt's return status"),
            _c("seconds", "number", "wall time from the probe's answer to the result"),
            _c("solver_seconds", "number", "the solver's own time"),
            _c("config_hash", "string", "sha256 of the planner config it was planned with"),
            _c("checks", "json", "target reached, joint limits, collisions"),
            _c("attempts", "integer", "1, or more when a crash left it pending"),
            _c("created_at", "datetime", "when it was asked for (UTC)"),
            _c("planned_at", "datetime", "when it was resolved (UTC)"),
        ),
    ),
    "moves": (
        "one row per game round",
        (
            PID,
            ROBOT,
            _c("round", "integer", "round number, from 1"),
            _c("human_object", "string", "object the participant took"),
            _c("human_object_reachable", "boolean", "ground truth: the robot could reach it too"),
            _c("robot_object", "string", "object the robot took, empty if it could reach none"),
            _c("created_at", "datetime", "when the move was stored (UTC)"),
        ),
    ),
    "ratings": (
        "one row per participant x robot x Likert item",
        (
            PID,
            ROBOT,
            _c("item", "string", "reachability, predictability, reliability or trust"),
            _c("value", "integer", "1 = strongly disagree ... 7 = strongly agree"),
            _c("created_at", "datetime", "when the rating was stored (UTC)"),
        ),
    ),
    "views": (
        "one row per demonstration view reported by the player",
        (
            PID,
            ROBOT,
            _c("demo_index", "integer", "the demonstration, from 0"),
            _c("duration_ms", "number", "playing time the player reported"),
            _c("complete", "boolean", "the view counted as watching the whole demonstration"),
            _c("created_at", "datetime", "server receive time (UTC)"),
        ),
    ),
    "events": (
        "the timeline: one row per event (step changes, resumes, exclusions, recruitment)",
        (
            _c("participant_id", "string", "the participant, empty for study-wide events"),
            _c("kind", "string", "what happened"),
            ROBOT,
            _c("data", "json", "details as a JSON object (e.g. the reason of an exclusion)"),
            _c("created_at", "datetime", "when (UTC)"),
        ),
    ),
    "steps": (
        "one row per participant x step reached, timed on the server's clock: the "
        "instructions begin at consent, each step ends when its answer is accepted and the "
        "next begins then",
        (
            PID,
            _c("index", "integer", f"the step, {STEP_INDEX}"),
            _c(
                "kind",
                "string",
                "instructions, calibration, probe (with probe steps), estimate, collaboration, "
                "survey, demographics or done",
            ),
            _c("robot", "string", "the robot of a robot's step, empty otherwise"),
            _c("started_at", "datetime", "when the step began (UTC)"),
            _c("finished_at", "datetime", "when it ended (UTC); empty for the current step"),
            _c("seconds", "number", "finished_at - started_at; empty for the current step"),
        ),
    ),
    "demographics": (
        "one row per participant who answered the demographics step",
        (
            PID,
            _c("age", "integer", "age in years, empty if not given"),
            _c(
                "gender", "string", "female, male, non-binary, prefer not to say, or self-described"
            ),
            _c("feedback", "string", "free-text feedback"),
            _c("created_at", "datetime", "when (UTC)"),
        ),
    ),
    "mturk_review": (
        "MTurk's batch review file: one row per MTurk participant with a decision, to upload on "
        "the requester site's review page (worker and assignment ids pseudonymised unless "
        "identify=true, and only the real ones can be uploaded)",
        (
            _c("AssignmentId", "string", "the MTurk assignment id"),
            _c("WorkerId", "string", "the MTurk worker id"),
            _c("Approve", "string", "x when the decision is approve, empty otherwise"),
            _c("Reject", "string", "the reason shown to the worker when the decision is reject"),
        ),
    ),
    "bonuses": (
        "one row per approved MTurk or Prolific participant with a bonus above 0 (worker and "
        "assignment ids pseudonymised unless identify=true)",
        (
            _c("platform", "string", "mturk or prolific"),
            _c("worker_id", "string", "the worker id (Prolific: the participant id)"),
            _c("assignment_id", "string", "the assignment id (Prolific: the submission id)"),
            _c(
                "amount",
                "number",
                "the bonus in the study config's bonus.currency (MTurk: US dollars), two "
                "decimals: the study config's rule (bonus.per_point per point of game reward "
                "summed over robots, 0 at least, bonus.max at most) unless the researcher gave one",
            ),
            _c("reason", "string", "the message the worker is shown with the bonus"),
        ),
    ),
}
TABLES = tuple(DICTIONARY)
FORMATS = ("csv", "json")


def dictionary(conditions: Sequence[str] = CONDITIONS) -> dict[str, tuple[str, tuple[Column, ...]]]:
    """The data dictionary of a study that runs ``conditions`` (the study's own: see
    :func:`app.services.study.study_config.stored_study_config`): its condition columns name
    them."""
    described = _c(CONDITION.name, CONDITION.type, condition_text(conditions))
    return {
        table: (text, tuple(described if c is CONDITION else c for c in columns))
        for table, (text, columns) in DICTIONARY.items()
    }


def pseudonym(secret_key: str, value: str) -> str:
    if not value:
        return ""
    digest = hmac.new(secret_key.encode(), value.encode(), hashlib.sha256).hexdigest()
    return digest[:PSEUDONYM_HEX]


def _iso(value: datetime | None) -> str | None:
    if value is None:
        return None
    return value.isoformat()


@dataclass(frozen=True)
class ExportOptions:
    secret_key: str
    identify: bool = False
    mode: str | None = "live"  # None: every mode


def _where(options: ExportOptions) -> Any:
    if options.mode is None:
        return and_(True)
    return Participant.mode == options.mode


def _participants(session: Session, o: ExportOptions) -> list[dict[str, Any]]:
    rows = []
    people = session.scalars(select(Participant).where(_where(o)).order_by(Participant.id)).all()
    study = session.get(Study, STUDY_ID)
    assessed = assess(session, people, min_minutes(study.config if study else None))
    reviews = {
        r.participant_id: r
        for r in session.scalars(
            select(Review)
            .join(Participant, Participant.id == Review.participant_id)
            .where(_where(o))
        )
    }
    for p in people:
        r = reviews.get(p.id)
        start, end = p.consent_at, p.completed_at
        q = assessed[p.id]
        rows.append(
            {
                "participant_id": p.public_id,
                "worker": p.worker_id if o.identify else pseudonym(o.secret_key, p.worker_id),
                "assignment": p.assignment_id
                if o.identify
                else pseudonym(o.secret_key, p.assignment_id),
                "hit_id": p.hit_id,
                "source": p.source,
                "mode": p.mode,
                "condition": p.condition,
                "probe_steps": p.probe_steps,
                "robot_order": "".join(p.robot_order or []),
                "draw": p.draws,
                "status": p.status,
                "slot_freed": p.slot_freed,
                "excluded": bool(p.excluded),
                "exclusion_reason": p.exclusion_reason,
                "step_index": p.step_index,
                "stimulus_set_id": p.stimulus_set_id,
                "consent_at": _iso(p.consent_at),
                "last_seen_at": _iso(p.last_seen_at),
                "completed_at": _iso(p.completed_at),
                "duration_minutes": (end - start).total_seconds() / 60.0
                if start is not None and end is not None
                else None,
                "minutes": q.minutes,
                "flags": ";".join(q.names),
                "completion_code": p.completion_code,
                "review": r.decision if r else None,
                "review_reason": r.reason if r else None,
                "bonus": money(r.bonus_cents) if r else None,
                "reviewed_at": _iso(r.reviewed_at) if r else None,
            }
        )
    return rows


def _observations(session: Session, o: ExportOptions) -> list[dict[str, Any]]:
    modes = [o.mode] if o.mode else ["live", "sandbox", "debug"]
    rows = []
    for mode in modes:
        rows += observations(
            session, Selection(mode=mode, include_partial=True, include_excluded=True)
        )
    return rows


def _point_answers(
    session: Session, o: ExportOptions, table: type[Estimate] | type[Probe]
) -> Iterator[dict[str, Any]]:
    """Streamed (at 10,000 participants the estimates are about a million rows): one row
    per participant, robot, (probe,) and query point, with the point and its truth."""
    set_ids = session.scalars(select(Participant.stimulus_set_id).where(_where(o)).distinct()).all()
    points = _query_points(session, set_ids)
    probe = table.probe if table is Probe else literal(None)
    order = (table.participant_id, table.robot, *((table.probe,) if table is Probe else ()))
    query = (
        select(
            Participant.public_id,
            Participant.stimulus_set_id,
            Participant.draws,
            table.robot,
            probe,
            table.query_index,
            table.selected,
            table.created_at,
        )
        .join(Participant, Participant.id == table.participant_id)
        .where(_where(o))
        .order_by(*order, table.query_index)
    )
    for public_id, set_id, draws, robot, t, index, selected, created_at in session.execute(
        query, execution_options={"yield_per": 10_000}
    ):
        point = points.get((set_id, robot, index), {})
        reachable = point.get("reachable")
        row: dict[str, Any] = {
            "participant_id": public_id,
            "robot": robot,
            "draw": None if draws is None else draws.get(robot),
        }
        if table is Probe:
            row["probe"] = t
        row |= {
            "query_index": index,
            "x": point.get("x"),
            "y": point.get("y"),
            "selected": bool(selected),
            "reachable": None if reachable is None else bool(reachable),
        }
        if table is Estimate:
            row["correct"] = None if reachable is None else bool(selected) == bool(reachable)
        row["created_at"] = _iso(created_at)
        yield row


def _estimates(session: Session, o: ExportOptions) -> Iterator[dict[str, Any]]:
    return _point_answers(session, o, Estimate)


def _probes(session: Session, o: ExportOptions) -> Iterator[dict[str, Any]]:
    return _point_answers(session, o, Probe)


def _planned_demos(session: Session, o: ExportOptions) -> list[dict[str, Any]]:
    query = (
        select(Participant.public_id, PlannedDemo)
        .join(Participant, Participant.id == PlannedDemo.participant_id)
        .where(_where(o))
        .order_by(PlannedDemo.participant_id, PlannedDemo.robot, PlannedDemo.demo_index)
    )
    rows = []
    for public_id, d in session.execute(query):
        belief = d.belief or {}
        plan = d.plan or {}
        rows.append(
            {
                "participant_id": public_id,
                "robot": d.robot,
                "demo_index": d.demo_index,
                "status": d.status,
                "fallback": bool(d.fallback),
                "reason": d.reason,
                "gamma": (belief.get("parameters") or {}).get("gamma"),
                "belief": belief,
                "pair": plan.get("pair"),
                "sigma": plan.get("sigma"),
                "solver_status": d.solver_status,
                "seconds": d.seconds,
                "solver_seconds": d.solver_seconds,
                "config_hash": d.config_hash,
                "checks": d.checks or {},
                "attempts": d.attempts,
                "created_at": _iso(d.created_at),
                "planned_at": _iso(d.planned_at),
            }
        )
    return rows


def _query_points(session: Session, set_ids: Iterable[int]) -> dict[tuple[int, str, int], Any]:
    out: dict[tuple[int, str, int], Any] = {}
    for set_id in set(set_ids):
        bundle = session.execute(
            select(StimulusSet.bundle).where(StimulusSet.id == set_id)
        ).scalar_one_or_none()
        for name, robot in (bundle or {}).get("robots", {}).items():
            for point in robot.get("query_points", []):
                out[(set_id, str(name), int(point["index"]))] = point
    return out


def _moves(session: Session, o: ExportOptions) -> list[dict[str, Any]]:
    query = (
        select(
            Participant.public_id,
            Participant.stimulus_set_id,
            GameMove.robot,
            GameMove.round,
            GameMove.human_object,
            GameMove.robot_object,
            GameMove.created_at,
        )
        .join(Participant, Participant.id == GameMove.participant_id)
        .where(_where(o))
        .order_by(GameMove.participant_id, GameMove.robot, GameMove.round)
    )
    result = list(session.execute(query))
    truth = ground_truth(session, {r.stimulus_set_id for r in result})
    rows = []
    for r in result:
        objects = truth.get(r.stimulus_set_id, {}).get(r.robot)
        reachable = None
        if objects is not None:
            found = [obj.reachable for obj in objects.objects if obj.id == r.human_object]
            reachable = found[0] if found else None
        rows.append(
            {
                "participant_id": r.public_id,
                "robot": r.robot,
                "round": r.round,
                "human_object": r.human_object,
                "human_object_reachable": reachable,
                "robot_object": r.robot_object,
                "created_at": _iso(r.created_at),
            }
        )
    return rows


def _simple(
    model: Any, fields: Sequence[str], order: Sequence[Any]
) -> Callable[[Session, ExportOptions], list[dict[str, Any]]]:
    def build(session: Session, o: ExportOptions) -> list[dict[str, Any]]:
        columns = [getattr(model, f) for f in fields]
        query = (
            select(Participant.public_id, *columns)
            .join(Participant, Participant.id == model.participant_id)
            .where(_where(o))
            .order_by(*order)
        )
        rows = []
        for r in session.execute(query):
            row: dict[str, Any] = {"participant_id": r[0]}
            for name, value in zip(fields, r[1:], strict=True):
                row[name] = _iso(value) if isinstance(value, datetime) else value
            rows.append(row)
        return rows

    return build


def _events(session: Session, o: ExportOptions) -> list[dict[str, Any]]:
    query = (
        select(Participant.public_id, Event.kind, Event.robot, Event.data, Event.created_at)
        .outerjoin(Participant, Participant.id == Event.participant_id)
        .order_by(Event.id)
    )
    if o.mode is not None:
        query = query.where((Participant.mode == o.mode) | (Event.participant_id.is_(None)))
    return [
        {
            "participant_id": pid,
            "kind": kind,
            "robot": robot,
            "data": data or {},
            "created_at": _iso(at),
        }
        for pid, kind, robot, data, at in session.execute(query)
    ]


def _steps(session: Session, o: ExportOptions) -> Iterator[dict[str, Any]]:
    """Streamed: one pass over the participants and their ``step`` events, in order."""
    query = (
        select(
            Participant.id,
            Participant.public_id,
            Participant.consent_at,
            Event.data,
            Event.created_at,
        )
        .outerjoin(Event, and_(Event.participant_id == Participant.id, Event.kind == "step"))
        .where(_where(o))
        .order_by(Participant.id, Event.id)
    )
    rows = session.execute(query, execution_options={"yield_per": 10_000})
    for _pid, group in groupby(rows, key=lambda r: r[0]):
        events = list(group)
        public_id, consent_at = events[0][1], events[0][2]
        changes = [(data or {}, at) for _i, _p, _c, data, at in events if at is not None]
        for step in step_times(consent_at, changes):
            yield {"participant_id": public_id, **step.to_dict()}


def _identified(o: ExportOptions, value: str) -> str:
    return value if o.identify else pseudonym(o.secret_key, value)


def _reviews(session: Session, o: ExportOptions, *clauses: Any) -> list[tuple[Participant, Review]]:
    query = (
        select(Participant, Review)
        .join(Review, Review.participant_id == Participant.id)
        .where(_where(o), *clauses)
        .order_by(Participant.id)
    )
    return [(p, r) for p, r in session.execute(query)]


def _mturk_review(session: Session, o: ExportOptions) -> list[dict[str, Any]]:
    return [
        {
            "AssignmentId": _identified(o, p.assignment_id),
            "WorkerId": _identified(o, p.worker_id),
            "Approve": "x" if r.decision == "approve" else None,
            "Reject": (r.reason or "") if r.decision == "reject" else None,
        }
        for p, r in _reviews(session, o, Participant.source == "mturk")
    ]


def _bonuses(session: Session, o: ExportOptions) -> list[dict[str, Any]]:
    study = session.get(Study, STUDY_ID)
    reason = bonus_rule(study.config if study else None).reason
    return [
        {
            "platform": p.source,
            "worker_id": _identified(o, p.worker_id),
            "assignment_id": _identified(o, p.assignment_id),
            "amount": money(r.bonus_cents),
            "reason": reason,
        }
        for p, r in _reviews(
            session,
            o,
            Participant.source.in_(("mturk", "prolific")),
            Review.decision == "approve",
            Review.bonus_cents > 0,
        )
    ]


BUILDERS: dict[str, Callable[[Session, ExportOptions], Iterable[dict[str, Any]]]] = {
    "participants": _participants,
    "observations": _observations,
    "estimates": _estimates,
    "probes": _probes,
    "planned_demos": _planned_demos,
    "moves": _moves,
    "ratings": _simple(
        Rating,
        ("robot", "item", "value", "created_at"),
        (Rating.participant_id, Rating.robot, Rating.item),
    ),
    "views": _simple(
        DemoView,
        ("robot", "demo_index", "duration_ms", "complete", "created_at"),
        (DemoView.participant_id, DemoView.id),
    ),
    "events": _events,
    "steps": _steps,
    "demographics": _simple(
        Demographics, ("age", "gender", "feedback", "created_at"), (Demographics.participant_id,)
    ),
    "mturk_review": _mturk_review,
    "bonuses": _bonuses,
}


def iter_rows(session: Session, table: str, options: ExportOptions) -> Iterator[dict[str, Any]]:
    if table not in BUILDERS:
        raise KeyError(table)
    return iter(BUILDERS[table](session, options))


def columns_of(table: str) -> list[str]:
    return [c.name for c in DICTIONARY[table][1]]


# What Excel, LibreOffice and Google Sheets take as the start of a formula.
FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")


def money(cents: int) -> Decimal:
    """An amount of cents as a number with two decimals: ``0.50`` in CSV (``str`` of a
    Decimal keeps its exponent), the number 0.5 in JSON."""
    return Decimal(int(cents)).scaleb(-2)


def _json_default(value: Any) -> Any:
    if isinstance(value, Decimal):
        return float(value)
    raise TypeError(f"cannot write {type(value).__name__} as JSON")


def csv_text(text: str) -> str:
    """A text cell that a spreadsheet cannot run: ``'`` before a formula's first character."""
    return "'" + text if text.startswith(FORMULA_STARTS) else text


def _csv_cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        # Upper case: R's read.csv takes TRUE/FALSE as logical (true/false stay text);
        # pandas reads either as bool.
        return "TRUE" if value else "FALSE"
    if isinstance(value, dict | list):
        return json.dumps(value, sort_keys=True)
    if isinstance(value, str):
        return csv_text(value)
    # Numbers as they are: a negative one stays a number for pandas and R.
    return str(value)


def csv_chunks(table: str, rows: Iterable[Mapping[str, Any]], batch: int = 5_000) -> Iterator[str]:
    """The CSV text in pieces of ``batch`` rows (header first), for streaming."""
    names = columns_of(table)
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    # The csv module quotes a cell holding the line terminator ("\n") but not a lone
    # carriage return, which pandas and R then take for the end of the line: a row with
    # one (a participant's text) has every cell quoted.
    quoted = csv.writer(out, lineterminator="\n", quoting=csv.QUOTE_ALL)
    writer.writerow(names)
    pending = 0
    for row in rows:
        cells = [_csv_cell(row.get(name)) for name in names]
        (quoted if any("\r" in cell for cell in cells) else writer).writerow(cells)
        pending += 1
        if pending >= batch:
            yield out.getvalue()
            out.seek(0)
            out.truncate()
            pending = 0
    yield out.getvalue()


def json_chunks(table: str, rows: Iterable[Mapping[str, Any]], batch: int = 5_000) -> Iterator[str]:
    """A JSON list of records in pieces, for streaming."""
    names = columns_of(table)
    yield "["
    first = True
    buffer: list[str] = []
    for row in rows:
        record = json.dumps({n: row.get(n) for n in names}, allow_nan=False, default=_json_default)
        buffer.append(record if first else "," + record)
        first = False
        if len(buffer) >= batch:
            yield "".join(buffer)
            buffer = []
    yield "".join(buffer) + "]"


def chunks(table: str, fmt: str, rows: Iterable[Mapping[str, Any]]) -> Iterator[str]:
    return csv_chunks(table, rows) if fmt == "csv" else json_chunks(table, rows)


def dictionary_json(conditions: Sequence[str] = CONDITIONS) -> dict[str, Any]:
    return {
        table: {
            "description": description,
            "columns": [
                {"name": c.name, "type": c.type, "description": c.description} for c in cols
            ],
        }
        for table, (description, cols) in dictionary(conditions).items()
    }


def dictionary_markdown(conditions: Sequence[str] = CONDITIONS) -> str:
    lines = [
        "# Data dictionary",
        "",
        "Every file is tidy: one row per observation of its kind.",
        "",
    ]
    for table, (description, cols) in dictionary(conditions).items():
        lines += [
            f"## {table}",
            "",
            description + ".",
            "",
            "| column | type | description |",
            "|---|---|---|",
        ]
        lines += [f"| `{c.name}` | {c.type} | {c.description} |" for c in cols]
        lines.append("")
    lines += [
        "## Quality flags",
        "",
        "The participants table's `flags` column names the flags that fired, separated by",
        "`;`. They are computed on the server from the stored times and answers and only",
        "inform: nothing excludes a participant automatically.",
        "",
        "| flag | fires when |",
        "|---|---|",
    ]
    lines += [f"| `{name}` | {meaning} |" for name, meaning in FLAGS.items()]
    lines.append("")
    lines += [
        "Files: `<table>.csv` (empty cell = missing, booleans TRUE/FALSE, times ISO 8601 UTC) and",
        "`<table>.json` (a list of records). Worker and assignment ids are HMAC-SHA256 pseudonyms",
        "under the server's secret key unless the archive was made with identify=true.",
        "",
        "In the CSV files, a text cell that starts with `=`, `+`, `-`, `@`, a tab or a carriage",
        "return has a `'` put before it, so that a spreadsheet shows it instead of running it",
        "as a formula (free text such as feedback and gender is typed by participants): a text",
        "cell starting with `'` and one of those characters had the `'` added. The JSON files",
        "hold every text unchanged. Numbers are never altered: a negative number stays a number.",
        "",
    ]
    return "\n".join(lines)


def archive_file(session: Session, options: ExportOptions) -> IO[bytes]:
    """A zip of every table in both formats and the data dictionary (JSON and Markdown) of
    the study's conditions, written table by table into a temporary file (memory stays
    small at any size); returned rewound."""
    conditions = stored_study_config(session).conditions
    spool: IO[bytes] = tempfile.SpooledTemporaryFile(max_size=16 * 2**20)  # noqa: SIM115
    with zipfile.ZipFile(spool, "w", zipfile.ZIP_DEFLATED) as zf:
        for table in TABLES:
            for fmt in FORMATS:
                with zf.open(f"{table}.{fmt}", "w") as entry:
                    for piece in chunks(table, fmt, iter_rows(session, table, options)):
                        entry.write(piece.encode())
        zf.writestr("data_dictionary.json", json.dumps(dictionary_json(conditions), indent=2))
        zf.writestr("README.md", dictionary_markdown(conditions))
        zf.writestr(
            "export.json",
            json.dumps(
                {
                    "exported_at": datetime.now(UTC).isoformat(),
                    "mode": options.mode or "all",
                    "identified": options.identify,
                }
            ),
        )
    spool.seek(0)
    return spool
