"""Arrivals: a new participant is assigned a condition and a robot order, or resumes.

The rule (docs/protocol.md, section 1, study design): the condition with the fewest
live participants, counting the completed and the active ones seen within the cutoff (not excluded;
sandbox and debug never count), random among ties. A traversal participant is also given
one draw of each robot's traversal pool (section 10) by the same rule among the traversal
participants of the same stimulus set and mode: per robot, the draw with the fewest,
random among ties. The choices and the insert happen
in one write transaction (SQLite: ``BEGIN IMMEDIATE``; PostgreSQL: the study row is
locked ``FOR UPDATE``), so simultaneous arrivals are serialised and no two can both
take the last free slot of a condition, or both the least shown draw.
"""

from __future__ import annotations

import secrets
import threading
import time
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import (
    ColumnElement,
    Connection,
    and_,
    func,
    insert,
    or_,
    select,
    update,
)
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.db import connection_write_transaction, database_key
from app.models import Event, Participant, Study, utcnow
from app.services.participant.debug_links import debug_token_expiry
from app.services.participant.participant_state import ParticipantState
from app.services.participant.participant_store import ParticipantStore
from app.services.participant.tokens import deleted_worker_hash, derive_token, hash_token
from app.services.recruitment.hit_expiry import note_recruitment_closed
from app.services.recruitment.prolific_returns import note_arrival
from app.services.review.quality import min_minutes
from app.services.study.stimuli import get_view
from app.vocabulary import ADAPTIVE, CONDITIONS, DRAWN, STUDY_ID

_random = secrets.SystemRandom()


class RecruitmentClosed(Exception):
    pass


class RepeatWorker(Exception):
    """The worker already has a run under another assignment (in this mode)."""


REPEAT_MESSAGE = (
    "You have already taken part in this study under another assignment; "
    "each worker can take part only once."
)


class ModeNotAllowed(Exception):
    """A mode the server does not grant this arrival (403 ``mode_not_allowed``)."""


class StudyNotReady(Exception):
    """No stimulus set is active yet (the server was not started with ``python -m app serve``)."""


@dataclass(frozen=True)
class Arrival:
    worker_id: str
    assignment_id: str
    hit_id: str
    source: str
    mode: str
    user_agent: str = ""
    turk_submit_to: str | None = None
    # Debug runs (pilots) may ask for a condition; everyone else is assigned one.
    condition: str | None = None


DEFAULT_RESERVATION = timedelta(minutes=5)


SANDBOX_SUBMIT_TO = "https://workersandbox.mturk.com"


def mode_allowed(
    mode: str,
    *,
    turk_submit_to: str | None,
    debug_link: str | None,
    secret_key: str,
    production: bool,
) -> bool:
    """Whether an arrival may run in ``mode``. Development allows every mode (the page's
    ``?debug=1``); production allows ``live``, ``sandbox`` only from MTurk's sandbox
    (its ``turkSubmitTo``) and ``debug`` only with a genuine, unexpired debug link."""
    if mode == "live" or not production:
        return True
    if mode == "sandbox":
        return turk_submit_to == SANDBOX_SUBMIT_TO
    if mode == "debug":
        return debug_token_expiry(secret_key, debug_link) is not None
    return False


def counted(
    now: datetime, active_cutoff: timedelta, reservation: timedelta = DEFAULT_RESERVATION
) -> ColumnElement[bool]:
    """The participants who count for assignment (within one mode): the completed, and
    the active seen within the cutoff; an arrival that has not answered anything since
    consent holds its slot only for ``reservation`` after it arrived, so arrivals that
    never answer (a bot, a worker who closes the tab) cannot fill a condition. A run that
    gave up its slot (``slot_freed``: a returned or timed-out Prolific submission,
    app/services/recruitment/prolific_returns.py, or a participant screened out by the comprehension
    cap) holds none, unless it completed."""
    return and_(
        Participant.excluded.is_(False),
        or_(
            Participant.status == "completed",
            and_(
                Participant.status == "active",
                Participant.slot_freed.is_(None),
                or_(
                    and_(
                        Participant.first_answer_at.is_not(None),
                        Participant.last_seen_at >= now - active_cutoff,
                    ),
                    and_(
                        Participant.first_answer_at.is_(None),
                        Participant.created_at >= now - min(reservation, active_cutoff),
                    ),
                ),
            ),
        ),
    )


def condition_counts(
    db: Session | Connection,
    now: datetime,
    active_cutoff: timedelta,
    mode: str = "live",
    reservation: timedelta = DEFAULT_RESERVATION,
    conditions: Sequence[str] = CONDITIONS,
) -> dict[str, int]:
    rows = db.execute(
        select(Participant.condition, func.count())
        .where(Participant.mode == mode, counted(now, active_cutoff, reservation))
        .group_by(Participant.condition)
    ).all()
    counts: dict[str, int] = dict.fromkeys(conditions, 0)
    for condition, n in rows:
        if condition in counts:
            counts[condition] = int(n)
    return counts


def completed_counts(
    db: Session | Connection,
    conditions: Sequence[str] = CONDITIONS,
    min_minutes: float = 0.0,
) -> dict[str, int]:
    """What recruitment targets count, per condition: live, non-excluded participants who
    completed the study (and took at least ``min_minutes`` from consent to completion,
    none by default; the study's targets pass the study config's speeder threshold,
    ``quality.min_minutes``, so that scripted runs that click through in seconds do not
    close recruitment). Arrivals that hold
    a slot but have not finished never count, so scripted arrivals cannot close
    recruitment."""
    rows = db.execute(
        select(Participant.condition, Participant.consent_at, Participant.completed_at).where(
            Participant.mode == "live",
            Participant.status == "completed",
            Participant.excluded.is_(False),
        )
    ).all()
    counts: dict[str, int] = dict.fromkeys(conditions, 0)
    least = timedelta(minutes=min_minutes)
    for condition, consent_at, completed_at in rows:
        if condition in counts and completed_at is not None and completed_at - consent_at >= least:
            counts[condition] += 1
    return counts


def draw_counts(
    db: Session | Connection,
    stimulus_set_id: int,
    robot: str,
    n_draws: int,
    now: datetime,
    active_cutoff: timedelta,
    mode: str = "live",
    reservation: timedelta = DEFAULT_RESERVATION,
) -> list[int]:
    """How many traversal participants who count (as for :func:`condition_counts`) were
    given each of ``robot``'s first ``n_draws`` draws of the stimulus set."""
    draw = Participant.draws[robot].as_integer()
    rows = db.execute(
        select(draw, func.count())
        .where(
            Participant.mode == mode,
            Participant.condition == DRAWN,
            Participant.stimulus_set_id == stimulus_set_id,
            counted(now, active_cutoff, reservation),
        )
        .group_by(draw)
    ).all()
    counts = [0] * n_draws
    for index, n in rows:
        if index is not None and 0 <= index < n_draws:
            counts[index] = int(n)
    return counts


def choose_draws(
    db: Session | Connection,
    stimulus_set_id: int,
    pool_sizes: Mapping[str, int],
    now: datetime,
    active_cutoff: timedelta,
    mode: str = "live",
    reservation: timedelta = DEFAULT_RESERVATION,
) -> dict[str, int]:
    """A new traversal participant's draw of each robot: the least given one, random among
    ties (``pool_sizes``: the draws in use per robot). Inside the arrival's write
    transaction, so two arrivals never both take the same least given draw."""
    chosen = {}
    for robot, n_draws in sorted(pool_sizes.items()):
        counts = draw_counts(
            db, stimulus_set_id, robot, n_draws, now, active_cutoff, mode, reservation
        )
        fewest = min(counts)
        chosen[robot] = _random.choice([k for k, n in enumerate(counts) if n == fewest])
    return chosen


def study_conditions(config: Mapping[str, Any] | None) -> tuple[str, ...]:
    """The conditions of the study config stored with the study (the paper's three)."""
    return tuple((config or {}).get("conditions") or CONDITIONS)


def close_if_targets_met(db: Session | Connection) -> bool:
    """Close recruitment once every condition has its target of completed participants.

    Core statements, in the caller's open write transaction: a participant's last answer
    runs this on the participant API's connection."""
    study = db.execute(_STUDY_TARGET).first()
    if study is None or not study.recruitment_open or study.target_per_condition is None:
        return False
    conditions = study_conditions(study.config)
    done = completed_counts(db, conditions, min_minutes(study.config))
    if min(done.values()) < study.target_per_condition:
        return False
    db.execute(update(Study).where(Study.id == STUDY_ID).values(recruitment_open=False))
    db.execute(insert(Event), [{"kind": "recruitment_closed", "data": {"reason": "targets met"}}])
    if isinstance(db, Session):
        db.expire_all()  # a Study loaded in the session reads the closed row again
    note_recruitment_closed(db)  # the HIT expires once this commits (hit_expiry.py)
    return True


_STUDY_TARGET = select(Study.recruitment_open, Study.target_per_condition, Study.config).where(
    Study.id == STUDY_ID
)


def mark_abandoned(db: Session | Connection, now: datetime, after: timedelta) -> list[int]:
    """Mark active participants silent for longer than ``after`` as abandoned.

    Idempotent and safe with several workers: the UPDATE only touches rows that are
    still active and stale, so a row is marked (and gets its event) once.
    """
    stale = (
        Participant.status == "active",
        Participant.last_seen_at < now - after,
    )
    ids = list(
        db.scalars(
            update(Participant)
            .where(*stale)
            .values(status="abandoned")
            .returning(Participant.id)
            .execution_options(synchronize_session=False)
        )
    )
    if ids:
        data = {"after_s": after.total_seconds()}
        db.execute(
            insert(Event),
            [{"participant_id": i, "kind": "abandoned", "data": data} for i in ids],
        )
    return ids


class AbandonmentSweep:
    """Runs :func:`mark_abandoned` at most once a minute per database and process.

    Arrivals and participants' requests call it; the assignment rule itself does not
    depend on it (it counts active participants by their last request), so the sweep
    only keeps the statuses current. Several workers sweeping at once is harmless.
    """

    def __init__(self, every_s: float = 60.0) -> None:
        self.every_s = every_s
        self._next: dict[str, float] = {}
        self._lock = threading.Lock()

    def due(self, db: Session | Connection) -> bool:
        key = database_key(db)
        with self._lock:
            if time.monotonic() < self._next.get(key, 0.0):
                return False
            self._next[key] = time.monotonic() + self.every_s
            return True

    def reset(self) -> None:
        with self._lock:
            self._next.clear()

    def run_if_due(self, db: Connection, now: datetime, after: timedelta) -> None:
        if self.due(db):
            with connection_write_transaction(db):
                mark_abandoned(db, now, after)


abandonment_sweep = AbandonmentSweep()


def worker_key(worker_id: str) -> str:
    """The form in which two worker IDs are compared: ``W-alice`` is ``w-alice``."""
    return worker_id.casefold()


@dataclass
class Found:
    """A worker's existing run: its participant, and the two fields a resume checks."""

    participant: ParticipantState
    assignment_id: str
    token_hash: str


def was_deleted(db: Connection, mode: str, worker_id: str, secret_key: str) -> bool:
    """Whether a run of this worker in this mode was deleted at their request
    (app/services/review/deletion.py): the audit keeps a keyed hash of the worker ID."""
    return ParticipantStore(db).was_deleted(mode, deleted_worker_hash(secret_key, worker_id))


def find_participant(db: Connection, mode: str, worker_id: str) -> Found | None:
    found = ParticipantStore(db).by_worker(mode, worker_key(worker_id))
    return None if found is None else Found(*found)


def _resume(db: Connection, existing: Found, arrival: Arrival, secret_key: str) -> ParticipantState:
    if existing.assignment_id != arrival.assignment_id:
        raise RepeatWorker(REPEAT_MESSAGE)
    participant = existing.participant
    token_hash = hash_token(derive_token(secret_key, participant.public_id))
    if existing.token_hash != token_hash:
        # The secret key was changed: the participant's token follows it.
        store = ParticipantStore(db)
        with connection_write_transaction(db):
            store.renew_token(participant.id, token_hash)
            store.insert(
                "event",
                {"participant_id": participant.id, "kind": "token_renewed", "created_at": utcnow()},
            )
    return participant


def arrive(
    db: Connection,
    arrival: Arrival,
    *,
    now: datetime,
    active_cutoff: timedelta,
    abandon_after: timedelta,
    secret_key: str,
    study_config_hash: str,
    reservation: timedelta = DEFAULT_RESERVATION,
    conditions: Sequence[str] = CONDITIONS,
    probes: bool = False,
    traversal_draws: int | None = None,
) -> tuple[ParticipantState, bool]:
    """Create the participant, or return the existing one; ``(participant, created)``.
    Core statements on ``db`` (the participant API's connection): one arrival per
    participant, but it was the costliest of its requests as ORM work."""
    existing = find_participant(db, arrival.mode, arrival.worker_id)
    if existing is not None:
        return _resume(db, existing, arrival, secret_key), False
    try:
        with connection_write_transaction(db):
            created = _insert(
                db,
                arrival,
                now=now,
                active_cutoff=active_cutoff,
                abandon_after=abandon_after,
                secret_key=secret_key,
                study_config_hash=study_config_hash,
                reservation=reservation,
                conditions=conditions,
                probes=probes,
                traversal_draws=traversal_draws,
            )
    except IntegrityError:
        # The same worker arrived twice at once and the other request won the insert.
        created = False
    if arrival.mode == "live":
        note_arrival(db)  # returned Prolific submissions free their slot (in the background)
    existing = find_participant(db, arrival.mode, arrival.worker_id)
    if existing is None:
        raise RuntimeError("a participant that raced this arrival vanished")
    if created:
        return existing.participant, True
    return _resume(db, existing, arrival, secret_key), False


def _insert(
    db: Connection,
    arrival: Arrival,
    *,
    now: datetime,
    active_cutoff: timedelta,
    abandon_after: timedelta,
    secret_key: str,
    study_config_hash: str,
    reservation: timedelta,
    conditions: Sequence[str] = CONDITIONS,
    probes: bool = False,
    traversal_draws: int | None = None,
) -> bool:
    """Whether the new participant was inserted (False: another request created this
    worker's run). ``traversal_draws``: how many of each robot's pool draws are given
    (the first so many; None: all)."""
    study = ParticipantStore(db).study_for_arrival()
    if study is None or study.stimulus_set_id is None:
        raise StudyNotReady("the study has no stimuli yet")
    if abandonment_sweep.due(db):
        mark_abandoned(db, now, abandon_after)
    if find_participant(db, arrival.mode, arrival.worker_id) is not None:
        return False
    if was_deleted(db, arrival.mode, arrival.worker_id, secret_key):
        # The worker took part and had their data deleted: still one run per worker.
        raise RepeatWorker(REPEAT_MESSAGE)
    if arrival.mode != "debug" and not study.recruitment_open:
        raise RecruitmentClosed()
    counts = condition_counts(db, now, active_cutoff, arrival.mode, reservation, conditions)
    # Reservations and participants still on their way balance the conditions but never
    # close recruitment: only completed participants do (close_if_targets_met, on the
    # last answer, closes it for good then).
    target = study.target_per_condition
    if arrival.mode == "live" and target is not None:
        done = completed_counts(db, conditions, min_minutes(study.config))
        if min(done.values()) >= target:
            raise RecruitmentClosed()
    if arrival.condition is not None:
        condition = arrival.condition
    else:
        fewest = min(counts.values())
        condition = _random.choice([c for c in conditions if counts[c] == fewest])
    view = get_view(db, study.stimulus_set_id)
    robots = sorted(view.robots)
    # Probe steps per robot: an adaptive participant always has them (section 9).
    probe_steps = view.demos_per_robot - 1 if probes or condition == ADAPTIVE else 0
    _random.shuffle(robots)
    draws = None
    if condition == DRAWN:
        draws = choose_draws(
            db,
            study.stimulus_set_id,
            view.pool_sizes(traversal_draws),
            now,
            active_cutoff,
            arrival.mode,
            reservation,
        )
    public_id = str(uuid.uuid4())
    store = ParticipantStore(db)
    participant_id = store.create(
        dict(
            public_id=public_id,
            token_hash=hash_token(derive_token(secret_key, public_id)),
            worker_id=arrival.worker_id,
            worker_key=worker_key(arrival.worker_id),
            assignment_id=arrival.assignment_id,
            hit_id=arrival.hit_id,
            source=arrival.source,
            mode=arrival.mode,
            condition=condition,
            robot_order=robots,
            draws=draws,
            probe_steps=probe_steps,
            step_index=0,
            status="active",
            excluded=False,
            stimulus_set_id=study.stimulus_set_id,
            study_config_hash=study_config_hash,
            game_seed=_random.randrange(2**62),
            user_agent=arrival.user_agent[:2000],
            turk_submit_to=arrival.turk_submit_to,
            consent_at=now,
            created_at=now,
            last_seen_at=now,
            step_started_at=now,
        ),
    )
    store.insert(
        "event",
        dict(
            participant_id=participant_id,
            kind="consent",
            data={
                "condition": condition,
                "robot_order": robots,
                "counts": counts,
                **({} if draws is None else {"draws": draws}),
            },
            created_at=now,
        ),
    )
    return True
