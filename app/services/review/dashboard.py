"""What the researcher sees and changes while the study runs: the overview, the participant
table and pages, exclusions, recruitment. No FastAPI here; routes call these functions.
"""

from __future__ import annotations

import math
import statistics
from collections import Counter
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np
from sqlalchemy import and_, false, func, or_, select
from sqlalchemy.orm import Session

from app.db import write_transaction
from app.models import (
    Demographics,
    DemoView,
    Estimate,
    Event,
    GameMove,
    InstructionAttempt,
    Participant,
    PlannedDemo,
    Probe,
    Rating,
    StimulusSet,
    Study,
)
from app.services.analysis.observations import effective_status, ground_truth
from app.services.analysis.simulated import model_from_bundle
from app.services.participant.assignment import close_if_targets_met, completed_counts
from app.services.participant.flow import total_steps
from app.services.recruitment.hit_expiry import note_recruitment_closed
from app.services.review import quality
from app.services.study.study_config import stored_study_config
from app.vocabulary import (
    ADAPTIVE,
    CATEGORIES,
    CONDITIONS,
    DRAWN,
    LIKERT_ITEMS,
    MODES,
    STUDY_ID,
    Condition,
)
from planner.belief import BeliefModel
from planner.belief import prior as belief_prior
from planner.belief import update as belief_update
from planner.game import from_moves
from planner.metrics import iou, iou_of_indices
from planner.stimuli import MEASURES, Bundle, BundleError, Demo, RobotStimuli, Simulated

MAX_PER_PAGE = 200
# Far past any study (200 a page), and small enough that the offset fits every database's
# integer: a page number from a URL is clamped to it, never sent to the database as is.
MAX_PAGE = 1_000_000


class NotFound(LookupError):
    """No participant with that id."""


def _iso(value: datetime | None) -> str | None:
    return value.isoformat() if value else None


def category(p: Participant, abandon_after_minutes: float, now: datetime) -> str:
    """The overview's category: excluded first, then the (effective) status."""
    if p.excluded:
        return "excluded"
    return effective_status(p.status, p.last_seen_at, abandon_after_minutes, now)


def get_study(session: Session, for_update: bool = False) -> Study:
    """The study row (created if missing); ``for_update`` re-reads and locks it, for changes."""
    study = session.get(
        Study, STUDY_ID, populate_existing=for_update, with_for_update=for_update or None
    )
    if study is None:
        study = Study(id=STUDY_ID, recruitment_open=True)
        session.add(study)
        session.flush()
    return study


# -- recruitment -----------------------------------------------------------------------------


def study_conditions(session: Session) -> tuple[str, ...]:
    """The study's conditions, from the study config stored with it: what every page of
    the dashboard counts, filters and shows."""
    return stored_study_config(session).conditions


def completed_per_condition(session: Session) -> dict[str, int]:
    """Completed, live, non-excluded participants per condition of the study who took at
    least the speeder threshold: what targets count (the participant side's own count,
    over the same stored conditions, so both sides close recruitment on the same
    numbers)."""
    config = stored_study_config(session)
    study = session.get(Study, STUDY_ID)
    return completed_counts(
        session, config.conditions, quality.min_minutes(study.config if study else None)
    )


def targets_reached(target: int | None, counts: dict[str, int]) -> bool:
    """Whether every condition of ``counts`` (each of the study's) has ``target``."""
    return target is not None and bool(counts) and min(counts.values()) >= target


def recruitment(session: Session) -> dict[str, Any]:
    study = get_study(session)
    counts = completed_per_condition(session)
    return {
        "open": bool(study.recruitment_open),
        "target_per_condition": study.target_per_condition,
        "completed_per_condition": counts,
        "targets_reached": targets_reached(study.target_per_condition, counts),
    }


def close_if_targets_reached(session: Session) -> bool:
    """Close recruitment once every condition reached its target; True if it closed now."""
    # Read first: the write lock is taken only when there is something to close (the
    # overview asks every few seconds).
    study = session.get(Study, STUDY_ID)
    if study is None or not study.recruitment_open or study.target_per_condition is None:
        return False
    if not targets_reached(study.target_per_condition, completed_per_condition(session)):
        return False
    with write_transaction(session):
        get_study(session, for_update=True)  # re-read and lock the row, then decide
        return close_if_targets_met(session)


def set_recruitment(
    session: Session, open_: bool, target_per_condition: int | None, *, set_target: bool = True
) -> dict[str, Any]:
    with write_transaction(session):
        study = get_study(session, for_update=True)
        study.recruitment_open = open_
        if not open_:
            note_recruitment_closed(session)  # the HIT expires after the commit
        if set_target:
            study.target_per_condition = target_per_condition
        session.add(
            Event(
                participant_id=None,
                kind="recruitment_changed",
                data={"open": open_, "target_per_condition": study.target_per_condition},
            )
        )
    close_if_targets_reached(session)
    return recruitment(session)


# -- overview --------------------------------------------------------------------------------


def overview(
    session: Session,
    abandon_after_minutes: float,
    active_cutoff_minutes: float,
    mode: str = "live",
    now: datetime | None = None,
) -> dict[str, Any]:
    now = now or datetime.now(UTC)
    close_if_targets_reached(session)
    people = session.execute(
        select(
            Participant.status,
            Participant.excluded,
            Participant.condition,
            Participant.last_seen_at,
            Participant.consent_at,
            Participant.completed_at,
        ).where(Participant.mode == mode)
    ).all()
    table: dict[str, dict[str, int]] = {
        c: dict.fromkeys(CATEGORIES, 0) for c in study_conditions(session)
    }
    totals: dict[str, int] = dict.fromkeys(CATEGORIES, 0)
    live_now = 0
    durations: list[float] = []
    for status, excluded, condition, last_seen, consent_at, completed_at in people:
        if excluded:
            cat = "excluded"
        else:
            cat = effective_status(status, last_seen, abandon_after_minutes, now)
        table.setdefault(condition, dict.fromkeys(CATEGORIES, 0))[cat] += 1
        totals[cat] += 1
        seen = last_seen
        if (
            cat == "active"
            and seen is not None
            and now - seen <= timedelta(minutes=active_cutoff_minutes)
        ):
            live_now += 1
        if status == "completed" and completed_at is not None and consent_at is not None:
            end, start = completed_at, consent_at
            assert end is not None and start is not None
            durations.append((end - start).total_seconds() / 60.0)
    started = totals["completed"] + totals["abandoned"]
    return {
        "mode": mode,
        "n_participants": len(people),
        "by_status": totals,
        "by_condition": table,
        "live_now": live_now,
        "completion_rate": (totals["completed"] / started) if started else None,
        "completion_rate_note": None if started else "no finished or abandoned participant yet",
        "median_duration_minutes": statistics.median(durations) if durations else None,
        "recruitment": recruitment(session),
    }


# -- participants ----------------------------------------------------------------------------


def _status_clause(status: str, abandon_after_minutes: float, now: datetime) -> Any:
    cutoff = now - timedelta(minutes=abandon_after_minutes)
    if status == "excluded":
        return Participant.excluded.is_(True)
    not_excluded = Participant.excluded.is_(False)
    if status == "active":
        return and_(
            not_excluded, Participant.status == "active", Participant.last_seen_at >= cutoff
        )
    if status == "abandoned":
        return and_(
            not_excluded,
            or_(
                Participant.status == "abandoned",
                and_(Participant.status == "active", Participant.last_seen_at < cutoff),
            ),
        )
    return and_(not_excluded, Participant.status == status)


SORTS = ("created", "minutes", "iou", "reward")


def study_min_minutes(session: Session) -> float:
    """The speeder threshold of the stored study config (``quality.min_minutes``)."""
    study = session.get(Study, STUDY_ID)
    return quality.min_minutes(study.config if study is not None else None)


def list_participants(
    session: Session,
    *,
    abandon_after_minutes: float,
    status: str | None = None,
    condition: str | None = None,
    mode: str | None = None,
    search: str | None = None,
    flagged: bool | None = None,
    sort: str = "created",
    order: str = "desc",
    page: int = 1,
    per_page: int = 50,
    now: datetime | None = None,
) -> dict[str, Any]:
    """A page of participants, each with its quality flags, minutes, mean IoU and total
    reward. ``flagged`` keeps the flagged (``True``) or unflagged (``False``) ones; ``sort``
    orders by arrival (the default, in SQL) or by minutes, IoU or reward (computed for
    every matching participant first; missing values last in either order)."""
    now = now or datetime.now(UTC)
    per_page = max(1, min(per_page, MAX_PER_PAGE))
    page = max(1, min(page, MAX_PAGE))
    sort = sort if sort in SORTS else "created"
    descending = order != "asc"
    clauses: list[Any] = []
    if status:
        clauses.append(_status_clause(status, abandon_after_minutes, now))
    if condition:
        clauses.append(Participant.condition == condition)
    if mode:
        clauses.append(Participant.mode == mode)
    if search and "\x00" in search:
        # No stored id holds a NUL (the API refuses them), and PostgreSQL cannot compare one.
        clauses.append(false())
    elif search:
        like = f"%{search.strip()}%"
        clauses.append(or_(Participant.public_id.like(like), Participant.worker_id.like(like)))
    where = and_(*clauses) if clauses else and_(True)
    threshold = study_min_minutes(session)
    by_arrival = (
        (Participant.created_at.desc(), Participant.id.desc())
        if descending
        else (Participant.created_at.asc(), Participant.id.asc())
    )
    offset = (page - 1) * per_page
    assessed: dict[int, quality.Quality] = {}
    if flagged is None and sort == "created":
        total = int(
            session.execute(select(func.count()).select_from(Participant).where(where)).scalar_one()
        )
        rows = list(
            session.scalars(
                select(Participant)
                .where(where)
                .order_by(*by_arrival)
                .offset(offset)
                .limit(per_page)
            ).all()
        )
    else:
        # Flags and scores are computed, not stored: every matching participant is assessed
        # (a fixed number of queries for all of them), then the page is cut.
        light = session.execute(
            select(
                Participant.id,
                Participant.public_id,
                Participant.status,
                Participant.stimulus_set_id,
                Participant.robot_order,
                Participant.consent_at,
                Participant.completed_at,
                Participant.last_seen_at,
            )
            .where(where)
            .order_by(*by_arrival)
        ).all()
        if flagged is not None or sort in ("iou", "reward"):
            assessed = quality.assess(session, light, threshold)
        if flagged is not None:
            light = [r for r in light if bool(assessed[r.id].flags) == flagged]

        def value(r: Any) -> float | None:
            if sort == "minutes":
                return quality.minutes_of(r)
            if sort in ("iou", "reward"):
                return getattr(assessed[r.id], sort)
            return None

        if sort != "created":
            known = [r for r in light if value(r) is not None]
            missing = [r for r in light if value(r) is None]
            # Stable: equal values keep the arrival order.
            known.sort(key=lambda r: value(r) or 0.0, reverse=descending)
            light = known + missing
        total = len(light)
        wanted = [r.id for r in light[offset : offset + per_page]]
        loaded = {
            p.id: p for p in session.scalars(select(Participant).where(Participant.id.in_(wanted)))
        }
        rows = [loaded[i] for i in wanted]
    missing_quality = [p for p in rows if p.id not in assessed]
    assessed.update(quality.assess(session, missing_quality, threshold))
    items = []
    for p in rows:
        item = summary(p, abandon_after_minutes, now)
        q = assessed[p.id]
        item.update(flags=q.names, minutes=q.minutes, iou=q.iou, reward=q.reward)
        items.append(item)
    return {
        "items": items,
        "total": total,
        "page": page,
        "per_page": per_page,
        "pages": max(1, math.ceil(total / per_page)),
        "sort": sort,
        "order": "desc" if descending else "asc",
        "flagged": flagged,
    }


def summary(p: Participant, abandon_after_minutes: float, now: datetime) -> dict[str, Any]:
    started, ended = p.consent_at, p.completed_at
    return {
        # (``id`` is the earlier name of ``participant_id``, as the exports and the monitor
        # call it; kept as an alias)
        "participant_id": p.public_id,
        "id": p.public_id,
        "worker_id": p.worker_id,
        "assignment_id": p.assignment_id,
        "hit_id": p.hit_id,
        "source": p.source,
        "mode": p.mode,
        "condition": p.condition,
        "robot_order": list(p.robot_order or []),
        "status": effective_status(p.status, p.last_seen_at, abandon_after_minutes, now),
        "stored_status": p.status,
        # RETURNED, TIMED-OUT (on Prolific) or SCREENED-OUT: the run holds no slot.
        "slot_freed": p.slot_freed,
        "excluded": bool(p.excluded),
        "exclusion_reason": p.exclusion_reason,
        "step_index": p.step_index,
        # How many steps the participant's own study has (probe steps included), as STEP's
        # total: the last one, done, is step_total - 1.
        "step_total": total_steps(p.robot_order or [], p.probe_steps),
        "consent_at": _iso(p.consent_at),
        "last_seen_at": _iso(p.last_seen_at),
        "completed_at": _iso(p.completed_at),
        "duration_minutes": (ended - started).total_seconds() / 60.0 if ended and started else None,
    }


def participant_exists(session: Session, public_id: str) -> bool:
    found = session.scalar(select(Participant.id).where(Participant.public_id == public_id))
    return found is not None


def _by_public_id(session: Session, public_id: str) -> Participant:
    participant = session.scalars(
        select(Participant).where(Participant.public_id == public_id)
    ).first()
    if participant is None:
        raise NotFound(public_id)
    return participant


def participant_detail(
    session: Session, public_id: str, abandon_after_minutes: float, now: datetime | None = None
) -> dict[str, Any]:
    """Everything about one participant: answers, scores per robot, game replays, timeline."""
    now = now or datetime.now(UTC)
    p = _by_public_id(session, public_id)
    truth = ground_truth(session, [p.stimulus_set_id]).get(p.stimulus_set_id, {})
    pid = p.id
    events = session.scalars(select(Event).where(Event.participant_id == pid)).all()
    attempts = session.scalars(
        select(InstructionAttempt).where(InstructionAttempt.participant_id == pid)
    ).all()
    views = session.scalars(select(DemoView).where(DemoView.participant_id == pid)).all()
    estimates = session.scalars(select(Estimate).where(Estimate.participant_id == pid)).all()
    moves = session.scalars(
        select(GameMove).where(GameMove.participant_id == pid).order_by(GameMove.round)
    ).all()
    ratings = session.scalars(select(Rating).where(Rating.participant_id == pid)).all()
    demo = session.scalars(select(Demographics).where(Demographics.participant_id == pid)).first()

    timeline: list[dict[str, Any]] = []
    timeline += [
        {"at": _iso(e.created_at), "kind": e.kind, "robot": e.robot, "data": e.data or {}}
        for e in events
    ]
    timeline += [
        {
            "at": _iso(a.created_at),
            "kind": "instructions_attempt",
            "robot": None,
            "data": {"passed": a.passed, "wrong": a.wrong, "answers": a.answers},
        }
        for a in attempts
    ]
    timeline += [
        {
            "at": _iso(v.created_at),
            "kind": "demo_view",
            "robot": v.robot,
            "data": {
                "demo_index": v.demo_index,
                "duration_ms": v.duration_ms,
                "complete": v.complete,
            },
        }
        for v in views
    ]
    timeline += [
        {
            "at": _iso(m.created_at),
            "kind": "game_move",
            "robot": m.robot,
            "data": {"round": m.round, "human": m.human_object, "robot": m.robot_object},
        }
        for m in moves
    ]
    timeline += [
        {"at": _iso(r.created_at), "kind": "rating", "robot": r.robot, "data": {r.item: r.value}}
        for r in ratings
    ]
    estimate_times: dict[str, datetime] = {}
    for e in estimates:
        t = e.created_at
        if t is not None and (e.robot not in estimate_times or t > estimate_times[e.robot]):
            estimate_times[e.robot] = t
    for robot, t in estimate_times.items():
        chosen = sorted(e.query_index for e in estimates if e.robot == robot and e.selected)
        timeline.append(
            {"at": t.isoformat(), "kind": "estimate", "robot": robot, "data": {"selected": chosen}}
        )
    if demo is not None:
        timeline.append(
            {
                "at": _iso(demo.created_at),
                "kind": "demographics",
                "robot": None,
                "data": {"age": demo.age, "gender": demo.gender, "feedback": demo.feedback},
            }
        )
    timeline.sort(key=lambda item: item["at"] or "")

    planned_rows = session.scalars(
        select(PlannedDemo)
        .where(PlannedDemo.participant_id == pid)
        .order_by(PlannedDemo.robot, PlannedDemo.demo_index)
    ).all()
    probe_rows = session.scalars(
        select(Probe).where(Probe.participant_id == pid).order_by(Probe.probe, Probe.query_index)
    ).all()
    robots = []
    for position, robot in enumerate(p.robot_order or []):
        known = truth.get(robot)
        robot_probes = probes_view([r for r in probe_rows if r.robot == robot])
        planned = planned_view(
            [r for r in planned_rows if r.robot == robot], robot_probes, known, p.condition
        )
        draw = None if p.draws is None else p.draws.get(robot)
        shown = shown_demos(known, p.condition, planned, draw) if known is not None else []
        robot_estimates = [e for e in estimates if e.robot == robot]
        selected = sorted(e.query_index for e in robot_estimates if e.selected)
        played = [(m.human_object, m.robot_object) for m in moves if m.robot == robot]
        state = from_moves(known.objects, played) if known is not None else None
        robots.append(
            {
                "robot": robot,
                "position": position + 1,
                # traversal: the draw of the robot's pool shown, and its seed
                "draw": draw,
                "draw_seed": known.draws()[draw].seed
                if (known is not None and draw is not None and draw < len(known.draws()))
                else None,
                "selected": selected,
                "reachable_queries": sorted(known.reachable_queries) if known else None,
                "n_queries": len(known.query_points) if known else None,
                "iou": iou_of_indices(selected, known.reachable_queries)
                if (known is not None and robot_estimates)
                else None,
                "reward": state.reward if (state is not None and played) else None,
                # Researcher-only: the ground truth the estimate is drawn over.
                "truth": truth_view(known) if known else None,
                "game": {
                    "objects": [o.to_dict() for o in known.objects] if known else [],
                    "moves": [m.to_dict() for m in state.moves] if state else [],
                    "remaining": list(state.remaining) if state else [],
                    "done": bool(state and state.done and played),
                    # What the participant's board drew: the robot and its demonstrations.
                    "geometry": known.geometry() if known else None,
                    "demos": shown,
                },
                # Researcher-only: the probes answered, and for the adaptive condition each
                # live-planned demonstration with the belief it was planned from.
                "probes": robot_probes,
                "planned_demos": planned,
                "ratings": {
                    r.item: r.value for r in ratings if r.robot == robot and r.item in LIKERT_ITEMS
                },
                "views": sum(1 for v in views if v.robot == robot),
            }
        )
    step_events = sorted((e for e in events if e.kind == "step"), key=lambda e: e.id)
    steps = quality.step_times(p.consent_at, ((e.data or {}, e.created_at) for e in step_events))
    assessed = quality.assess(session, [p], study_min_minutes(session))[p.id]
    return {
        "participant": summary(p, abandon_after_minutes, now),
        "flags": [f.to_dict() for f in assessed.flags],
        "minutes": assessed.minutes,
        "iou": assessed.iou,
        "reward": assessed.reward,
        "steps": [s.to_dict() for s in steps],
        "completion_code": p.completion_code,
        "user_agent": p.user_agent,
        "stimulus_set_id": p.stimulus_set_id,
        "robots": robots,
        "demographics": None
        if demo is None
        else {"age": demo.age, "gender": demo.gender, "feedback": demo.feedback},
        "instruction_attempts": len(attempts),
        "timeline": timeline,
    }


def probes_view(rows: Sequence[Probe]) -> list[dict[str, Any]]:
    """One robot's probes in order: each probe's number and its selected query points."""
    by: dict[int, dict[str, Any]] = {}
    for r in rows:
        entry = by.setdefault(r.probe, {"probe": r.probe, "selected": [], "at": None})
        if r.selected:
            entry["selected"].append(r.query_index)
        at = _iso(r.created_at)
        if at and (entry["at"] is None or at > entry["at"]):
            entry["at"] = at
    return [by[k] for k in sorted(by)]


def _served(row: PlannedDemo, known: RobotStimuli | None) -> Demo | None:
    """The demonstration the participant was served for ``row``: the planned one, or the
    bundle's belief demonstration it fell back to (also while it is still pending)."""
    if row.status == "planned" and row.demo:
        try:
            return Demo.from_json(row.demo, f"planned demo {row.demo_index}")
        except BundleError:
            pass
    if known is None:
        return None
    belief = known.demos("belief")
    return belief[row.demo_index] if row.demo_index < len(belief) else None


def planned_view(
    rows: Sequence[PlannedDemo],
    probes: Sequence[dict[str, Any]],
    known: RobotStimuli | None,
    condition: str,
) -> list[dict[str, Any]]:
    """An adaptive participant's planned demonstrations of one robot, in order: each with
    the fitted belief it was planned from, the solver's status and time, whether it fell
    back (and why), the probe it followed (probe t precedes demo t) and the demonstration
    served. Empty for the other conditions."""
    if condition != ADAPTIVE:
        return []
    probe_of = {p["probe"]: p for p in probes}
    out = []
    for r in sorted(rows, key=lambda r: r.demo_index):
        demo = _served(r, known)
        out.append(
            {
                "demo_index": r.demo_index,
                "status": r.status,
                "fallback": bool(r.fallback),
                "reason": r.reason,
                "belief": r.belief,
                "plan": r.plan,
                "checks": r.checks,
                "solver_status": r.solver_status,
                "seconds": r.seconds,
                "solver_seconds": r.solver_seconds,
                "config_hash": r.config_hash,
                "attempts": r.attempts,
                "created_at": _iso(r.created_at),
                "planned_at": _iso(r.planned_at),
                "probe": probe_of.get(r.demo_index),
                "demo": demo.public(r.demo_index) if demo is not None else None,
            }
        )
    return out


def shown_demos(
    known: RobotStimuli,
    condition: str,
    planned: Sequence[dict[str, Any]],
    draw: int | None = None,
) -> list[dict[str, Any]]:
    """The demonstrations the participant's board drew: the condition's own (traversal: of
    the participant's ``draw``), or for the adaptive condition the bundle's belief
    demonstrations with the planned ones in place."""
    if condition != ADAPTIVE:
        return [d.public(i) for i, d in enumerate(known.demos(condition, draw))]
    shown = [d.public(i) for i, d in enumerate(known.demos("belief"))]
    for entry in planned:
        t = entry["demo_index"]
        if entry["demo"] is not None and 0 < t < len(shown):
            shown[t] = entry["demo"]
    return shown


def set_excluded(
    session: Session, public_id: str, excluded: bool, reason: str, by: str = "admin"
) -> dict[str, Any]:
    """Exclude or re-include a participant; the reason goes into the participant's history."""
    with write_transaction(session):
        p = _by_public_id(session, public_id)
        previous = bool(p.excluded)
        p.excluded = excluded
        p.exclusion_reason = reason if excluded else None
        session.add(
            Event(
                participant_id=p.id,
                kind="excluded" if excluded else "included",
                data={"reason": reason, "by": by, "previously_excluded": previous},
            )
        )
    return {"id": public_id, "excluded": excluded, "exclusion_reason": p.exclusion_reason}


def exclusion_history(session: Session, public_id: str) -> list[dict[str, Any]]:
    p = _by_public_id(session, public_id)
    events = session.scalars(
        select(Event)
        .where(Event.participant_id == p.id, Event.kind.in_(("excluded", "included")))
        .order_by(Event.id)
    ).all()
    return [{"at": _iso(e.created_at), "kind": e.kind, **(e.data or {})} for e in events]


def mode_counts(session: Session) -> dict[str, int]:
    rows = session.execute(select(Participant.mode, func.count()).group_by(Participant.mode)).all()
    counts: Counter[str] = Counter({m: 0 for m in MODES})
    counts.update({str(m): int(n) for m, n in rows})
    return dict(counts)


# -- stimuli ---------------------------------------------------------------------------------

MAX_GRID_AXIS = 80


def current_stimulus_set(session: Session) -> StimulusSet | None:
    study = session.get(Study, STUDY_ID)
    if study is not None and study.stimulus_set_id is not None:
        return session.get(StimulusSet, study.stimulus_set_id)
    return session.scalars(select(StimulusSet).order_by(StimulusSet.id.desc())).first()


def _coarse_grid(robot: RobotStimuli) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The robot's ground-truth grid, every k-th cell so no axis has more than
    MAX_GRID_AXIS: x, y and reachable[i, j] at (x[i], y[j]) (empty without a grid)."""
    grid = robot.grid
    gx = np.asarray(grid.x if grid else [], dtype=float)
    gy = np.asarray(grid.y if grid else [], dtype=float)
    reach = np.asarray(grid.reachable if grid else [], dtype=float).reshape(gx.size, gy.size)
    sx = max(1, math.ceil(gx.size / MAX_GRID_AXIS))
    sy = max(1, math.ceil(gy.size / MAX_GRID_AXIS))
    return gx[::sx], gy[::sy], reach[::sx, ::sy]


def truth_view(robot: RobotStimuli) -> dict[str, Any]:
    """The ground truth a researcher's drawing of an estimate needs (never a participant's):
    every query point with its ``reachable`` flag and the coarse reachable grid."""
    gx, gy, reach = _coarse_grid(robot)
    return {
        "query_points": [p.to_json() for p in robot.query_points],
        "grid": {"x": gx.tolist(), "y": gy.tolist(), "reachable": reach.astype(int).tolist()},
    }


# What the stimulus viewer shows of the adaptive condition: its demonstrations are planned
# live for each participant (their own page shows them); every one of them starts from
# belief's first demonstration and falls back to belief's, so those are drawn.
ADAPTIVE_SHOWN_AS: Condition = "belief"
ADAPTIVE_NOTE = (
    "Planned live for each participant from their probes (each participant's page shows "
    "theirs); shown: belief's demonstrations, the first of which every adaptive participant "
    "sees and the others of which they get when a plan fails or is late."
)


def stimuli_overview(
    bundle: Bundle, conditions: Sequence[str] = CONDITIONS, model: BeliefModel | None = None
) -> dict[str, Any]:
    """Per robot x condition of the study (``conditions``): the demos, the true reachable
    grid and the simulated belief on that grid after each demo (planner.belief, the
    project's one belief model); for traversal the same for every draw of its pool. The
    adaptive condition has no demos of its own in the bundle: its entry is belief's, with
    ``shown_as`` and a ``note`` that say so. ``figures`` lists every demo set a
    participant can see with the simulated figures the bundle records for it (IoU over the
    grid and the query points, expected reward; a draw's percentile among the reference
    seeds): researchers' numbers, never a participant's."""
    if model is None:
        model = model_from_bundle(bundle).belief
    robots: dict[str, Any] = {}
    for name, robot in bundle.robots.items():
        gx, gy, reach = _coarse_grid(robot)
        shown: dict[str, Any] = {}
        figures = []
        # Each of the bundle's conditions drawn once, the adaptive one as belief's.
        drawn = {*conditions, *([ADAPTIVE_SHOWN_AS] if ADAPTIVE in conditions else [])}
        for condition in (c for c in CONDITIONS if c in drawn):
            stimuli = robot.conditions[condition]
            shown[condition] = {
                **_played(model, robot, stimuli.demos),
                "seed": stimuli.statistics.get("seed"),
                "simulated": None if stimuli.simulated is None else stimuli.simulated.to_json(),
            }
            if condition != DRAWN:
                if condition in conditions:
                    figures.append(_figures(condition, None, None, stimuli.simulated, None))
                continue
            shown[condition]["draws"] = [
                {
                    "draw": k,
                    "seed": draw.seed,
                    "simulated": None if draw.simulated is None else draw.simulated.to_json(),
                    "percentile": draw.percentile,
                    **_played(model, robot, draw.demos),
                }
                for k, draw in enumerate(stimuli.draws)
            ]
            for key in ("reference", "pool", "simulated_iou_mean", "simulated_iou_se"):
                shown[condition][key] = stimuli.statistics.get(key)
            figures += [
                _figures(condition, k, d.seed, d.simulated, d.percentile)
                for k, d in enumerate(stimuli.draws)
            ]
        if ADAPTIVE in conditions:
            shown[ADAPTIVE] = {
                **shown[ADAPTIVE_SHOWN_AS],
                "shown_as": ADAPTIVE_SHOWN_AS,
                "note": ADAPTIVE_NOTE,
            }
        shown = {c: shown[c] for c in conditions}
        robots[name] = {
            "kind": robot.kind,
            "workspace": robot.workspace,
            "grid": {"x": gx.tolist(), "y": gy.tolist(), "reachable": reach.astype(int).tolist()},
            "query_points": [p.to_json() for p in robot.query_points],
            "objects": [o.to_dict() for o in robot.objects],
            "conditions": shown,
            "figures": figures,
        }
    return {
        "content_hash": bundle.content_hash,
        "schema": bundle.schema,
        "warnings": list(bundle.warnings or ()),
        "belief_model": {
            "kind": model.KIND,
            "gamma": model.gamma,
            "d0": model.d0,
            "weight": model.weight,
            "prior": model.prior,
        },
        "robots": robots,
    }


def _played(model: BeliefModel, robot: RobotStimuli, demos: Sequence[Demo]) -> dict[str, Any]:
    """A demo set on the stimuli page: its demos, and the simulated belief on the robot's
    coarse grid with its grid IoU after each of them."""
    gx, gy, reach = _coarse_grid(robot)
    xx, yy = np.meshgrid(gx, gy, indexing="ij")
    points = np.column_stack([xx.ravel(), yy.ravel()])
    truth = reach.ravel() > 0.5
    belief = belief_prior(model, len(points))
    beliefs, ious = [], []
    for demo in demos:
        belief = belief_update(model, belief, points, demo.path, robot.workspace_width)
        beliefs.append(np.round(belief, 3).reshape(gx.size, gy.size).tolist())
        ious.append(iou(belief > 0.5, truth))
    return {
        "demos": [
            {
                **demo.public(i),
                "target": demo.target,
                "simulated_iou_after": demo.simulated_iou_after,
            }
            for i, demo in enumerate(demos)
        ],
        "beliefs": beliefs,
        "grid_iou_after": ious,
    }


def _figures(
    condition: str,
    draw: int | None,
    seed: int | None,
    simulated: Simulated | None,
    percentile: Mapping[str, float] | None,
) -> dict[str, Any]:
    """One row of the stimuli page's table: a demo set and its simulated figures (None
    where a schema-1 bundle has none)."""
    return {
        "condition": condition,
        "draw": draw,
        "seed": seed,
        **(dict.fromkeys(MEASURES) if simulated is None else simulated.to_json()),
        **{f"percentile_{m}": None if percentile is None else percentile.get(m) for m in MEASURES},
    }
