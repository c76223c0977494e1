"""The database's tables. Alembic migrations (migrations/) are the only thing that changes them.

Every answer a participant gives is a row of its own, written when it is given.
Ground truth lives in the stored stimulus set, never in the participant's rows.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    MetaData,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.engine import Dialect
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship
from sqlalchemy.types import TypeDecorator

NAMING_CONVENTION = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


def utcnow() -> datetime:
    return datetime.now(UTC)


class UTCDateTime(TypeDecorator[datetime]):
    """A moment in UTC, read back timezone-aware from every database.

    PostgreSQL keeps the zone (``timestamptz``); SQLite keeps the text without it and
    hands back naive values, which are UTC since every stored moment is converted to UTC
    on the way in. A naive moment given to store is refused: its zone is unknown.
    """

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError(f"a naive datetime cannot be stored (its zone is unknown): {value}")
        return value.astimezone(UTC)

    def process_result_value(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)
    type_annotation_map = {dict[str, Any]: JSON, list[Any]: JSON, datetime: UTCDateTime}


class StimulusSet(Base):
    """One stimulus bundle written by ``planner generate``, keyed by its content hash."""

    __tablename__ = "stimulus_set"

    id: Mapped[int] = mapped_column(primary_key=True)
    content_hash: Mapped[str] = mapped_column(String(64), unique=True)
    config_hash: Mapped[str] = mapped_column(String(64))
    planner_version: Mapped[str] = mapped_column(String(32))
    schema: Mapped[str] = mapped_column(String(32))
    bundle: Mapped[dict[str, Any]] = mapped_column(JSON)
    source: Mapped[str] = mapped_column(String(500), default="")
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)


class Study(Base):
    """The study's state that researchers change while it runs (a single row, id 1)."""

    __tablename__ = "study"

    id: Mapped[int] = mapped_column(primary_key=True)
    recruitment_open: Mapped[bool] = mapped_column(Boolean, default=True)
    target_per_condition: Mapped[int | None] = mapped_column(Integer, nullable=True)
    # The stimulus set new participants are given.
    stimulus_set_id: Mapped[int | None] = mapped_column(
        ForeignKey("stimulus_set.id"), nullable=True
    )
    config_hash: Mapped[str] = mapped_column(String(64), default="")
    config: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow, onupdate=utcnow)


class Participant(Base):
    __tablename__ = "participant"
    __table_args__ = (
        # One run per worker in each mode (live, sandbox, debug), whatever the ID's case.
        UniqueConstraint("mode", "worker_id"),
        UniqueConstraint("mode", "worker_key"),
        Index("ix_participant_assignment", "mode", "condition", "status"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    # The public identifier researchers and exports use; unguessable, not the token.
    public_id: Mapped[str] = mapped_column(String(36), unique=True)
    # sha256 of the session token; the token itself is never stored.
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    worker_id: Mapped[str] = mapped_column(String(200))
    # The worker ID casefolded: ``W-alice`` and ``w-alice`` are one worker.
    worker_key: Mapped[str] = mapped_column(String(200))
    assignment_id: Mapped[str] = mapped_column(String(200), default="")
    hit_id: Mapped[str] = mapped_column(String(200), default="")
    source: Mapped[str] = mapped_column(String(16))  # mturk | prolific | direct
    mode: Mapped[str] = mapped_column(String(16))  # live | sandbox | debug
    condition: Mapped[str] = mapped_column(String(16))  # belief|static|traversal|adaptive
    # Probe steps per robot (docs/protocol.md, section 9): 0 in the paper's design; T - 1
    # for an adaptive participant, or for anyone when the study config had probes on.
    probe_steps: Mapped[int] = mapped_column(Integer, default=0, server_default="0")
    robot_order: Mapped[list[Any]] = mapped_column(JSON)
    # A traversal participant's draw of each robot's pool, {robot: index into the stimulus
    # set's traversal draws} (docs/protocol.md, section 10); None for the other conditions.
    draws: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    step_index: Mapped[int] = mapped_column(Integer, default=0)
    status: Mapped[str] = mapped_column(String(16), default="active")
    # Why the run gave up its condition slot before completing, if it did: RETURNED or
    # TIMED-OUT (its Prolific submission's status, app/services/recruitment/prolific_returns.py) or
    # SCREENED-OUT (the comprehension cap, app/services/participant/answers.py); None otherwise.
    slot_freed: Mapped[str | None] = mapped_column(String(16), nullable=True)
    excluded: Mapped[bool] = mapped_column(Boolean, default=False)
    exclusion_reason: Mapped[str | None] = mapped_column(Text, nullable=True)
    stimulus_set_id: Mapped[int] = mapped_column(ForeignKey("stimulus_set.id"))
    study_config_hash: Mapped[str] = mapped_column(String(64), default="")
    # Seed of the robot's moves in the collaboration game (per participant).
    game_seed: Mapped[int] = mapped_column(BigInteger)
    user_agent: Mapped[str] = mapped_column(Text, default="")
    turk_submit_to: Mapped[str | None] = mapped_column(String(500), nullable=True)
    completion_code: Mapped[str | None] = mapped_column(String(64), nullable=True)
    consent_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    last_seen_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    completed_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    # When the current step began, on the server's clock (the view clock counts from it).
    step_started_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    # The first answer after consent; until then the arrival only holds a reservation.
    first_answer_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)

    stimulus_set: Mapped[StimulusSet] = relationship()


class InstructionAttempt(Base):
    __tablename__ = "instruction_attempt"

    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participant.id"), index=True)
    answers: Mapped[dict[str, Any]] = mapped_column(JSON)
    passed: Mapped[bool] = mapped_column(Boolean)
    wrong: Mapped[list[Any]] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)


class DemoView(Base):
    """One report of a demonstration played, with the player's duration."""

    __tablename__ = "demo_view"

    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participant.id"), index=True)
    robot: Mapped[str] = mapped_column(String(8))
    demo_index: Mapped[int] = mapped_column(Integer)
    duration_ms: Mapped[float] = mapped_column(Float)
    complete: Mapped[bool] = mapped_column(Boolean)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)


class Estimate(Base):
    """One query point of one participant's reachability estimate for one robot."""

    __tablename__ = "estimate"
    __table_args__ = (UniqueConstraint("participant_id", "robot", "query_index"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participant.id"), index=True)
    robot: Mapped[str] = mapped_column(String(8))
    query_index: Mapped[int] = mapped_column(Integer)
    selected: Mapped[bool] = mapped_column(Boolean)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)


class GameMove(Base):
    """One round of the collaboration game: the human's pick and the robot's answer."""

    __tablename__ = "game_move"
    __table_args__ = (UniqueConstraint("participant_id", "robot", "round"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participant.id"), index=True)
    robot: Mapped[str] = mapped_column(String(8))
    round: Mapped[int] = mapped_column(Integer)
    human_object: Mapped[str] = mapped_column(String(32))
    robot_object: Mapped[str | None] = mapped_column(String(32), nullable=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)


class Rating(Base):
    """One Likert answer (1-7) of one participant about one robot."""

    __tablename__ = "rating"
    __table_args__ = (UniqueConstraint("participant_id", "robot", "item"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participant.id"), index=True)
    robot: Mapped[str] = mapped_column(String(8))
    item: Mapped[str] = mapped_column(String(32))
    value: Mapped[int] = mapped_column(Integer)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)


class Demographics(Base):
    __tablename__ = "demographics"

    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participant.id"), unique=True)
    age: Mapped[int | None] = mapped_column(Integer, nullable=True)
    gender: Mapped[str | None] = mapped_column(String(200), nullable=True)
    feedback: Mapped[str | None] = mapped_column(Text, nullable=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)


class Event(Base):
    """The timeline: step changes, resumes, exclusions, anything worth a timestamp."""

    __tablename__ = "event"

    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int | None] = mapped_column(
        ForeignKey("participant.id"), index=True, nullable=True
    )
    kind: Mapped[str] = mapped_column(String(64))
    robot: Mapped[str | None] = mapped_column(String(8), nullable=True)
    data: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)


class AdminSession(Base):
    """A researcher's dashboard login; the signed cookie names it, and logging out ends it."""

    __tablename__ = "admin_session"

    id: Mapped[int] = mapped_column(primary_key=True)
    sid: Mapped[str] = mapped_column(String(64), unique=True)
    client: Mapped[str] = mapped_column(String(64), default="")
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    expires_at: Mapped[datetime] = mapped_column(UTCDateTime())
    ended_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)


class Review(Base):
    """The researcher's decision on a finished participant: approve (with a bonus, in cents)
    or reject (with a reason). It may change until a call carrying it reached a platform."""

    __tablename__ = "review"

    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participant.id"), unique=True)
    decision: Mapped[str] = mapped_column(String(16))  # approve | reject
    reason: Mapped[str | None] = mapped_column(Text, nullable=True)
    # The bonus to pay, in cents (0 for a rejection); from the study config's rule unless
    # the researcher gave one.
    bonus_cents: Mapped[int] = mapped_column(Integer, default=0)
    bonus_from_rule: Mapped[bool] = mapped_column(Boolean, default=True)
    reviewed_by: Mapped[str] = mapped_column(String(16), default="")
    reviewed_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)


class PayoutCall(Base):
    """One call to a recruiting platform (approve, reject, bonus, expire a HIT), stored
    before it is sent: a call already ``sent`` is never sent again, and one left
    ``pending`` (its answer never came back) is retried with the same ``unique_token``.
    Only the run holding the call's lease sends it (app/services/review/leases.py)."""

    __tablename__ = "payout_call"
    __table_args__ = (Index("ix_payout_call_participant_action", "participant_id", "action"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    # Empty for a study-wide call (expiring a HIT).
    participant_id: Mapped[int | None] = mapped_column(ForeignKey("participant.id"), nullable=True)
    platform: Mapped[str] = mapped_column(String(16))  # mturk | prolific
    action: Mapped[str] = mapped_column(String(16))  # approve | reject | bonus | expire_hit
    # MTurk's sandbox endpoint rather than the live one.
    sandbox: Mapped[bool] = mapped_column(Boolean, default=False)
    request: Mapped[dict[str, Any]] = mapped_column(JSON)
    unique_token: Mapped[str] = mapped_column(String(64), unique=True)
    status: Mapped[str] = mapped_column(
        String(16), default="pending"
    )  # pending|sent|failed|cancelled
    # Prolific's bulk bonus payment id, once it is set up; ``stage`` says how far a
    # Prolific bonus got: "" (nothing yet), "created" (set up), "paying" (pay requested).
    external_id: Mapped[str | None] = mapped_column(String(100), nullable=True)
    stage: Mapped[str] = mapped_column(String(16), default="")
    response: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    attempted_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    sent_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    # The run sending the call now, and until when it may (both empty: nobody is).
    lease_owner: Mapped[str | None] = mapped_column(String(64), nullable=True)
    lease_expires_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    # The deletion that removed the call's participant: the call stays, as a record of
    # money sent, with the participant's identifiers taken out of it.
    deletion_id: Mapped[int | None] = mapped_column(ForeignKey("deletion.id"), nullable=True)


class Probe(Base):
    """One query point of one probe: the participant's answer, between two
    demonstrations, to where the hand can reach now (``probe`` t precedes demo t)."""

    __tablename__ = "probe"
    __table_args__ = (UniqueConstraint("participant_id", "robot", "probe", "query_index"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participant.id"), index=True)
    robot: Mapped[str] = mapped_column(String(8))
    probe: Mapped[int] = mapped_column(Integer)
    query_index: Mapped[int] = mapped_column(Integer)
    selected: Mapped[bool] = mapped_column(Boolean)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)


class PlannedDemo(Base):
    """A demonstration planned live for an adaptive participant (demo ``demo_index`` of a
    robot, from 1), with the belief it was planned from; or the fallback to the bundle's
    belief demonstration when the solve failed, missed its budget or failed its checks.
    ``status``: pending (being planned), planned, fallback."""

    __tablename__ = "planned_demo"
    __table_args__ = (UniqueConstraint("participant_id", "robot", "demo_index"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participant.id"), index=True)
    robot: Mapped[str] = mapped_column(String(8))
    demo_index: Mapped[int] = mapped_column(Integer)
    status: Mapped[str] = mapped_column(String(16), default="pending")
    fallback: Mapped[bool] = mapped_column(Boolean, default=False)
    reason: Mapped[str | None] = mapped_column(Text, nullable=True)
    # The fitted belief model (parameters, log-likelihood, answers) it was planned from.
    belief: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    # The (start, target) pair chosen, the candidates' sigma, the solver's statistics.
    plan: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    solver_status: Mapped[str | None] = mapped_column(String(64), nullable=True)
    # Wall time from the request to plan it to its result, and the solver's own time.
    seconds: Mapped[float | None] = mapped_column(Float, nullable=True)
    solver_seconds: Mapped[float | None] = mapped_column(Float, nullable=True)
    config_hash: Mapped[str] = mapped_column(String(64), default="")
    # Target reached, joint limits, collisions: each check's name and outcome.
    checks: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    # The demonstration in the bundle's format (frames, ee, fps, duration_s, q, ...).
    demo: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    attempts: Mapped[int] = mapped_column(Integer, default=1)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    planned_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)


class Deletion(Base):
    """A participant deleted at their request (the consent promises it): when, a keyed
    hash of the worker ID (HMAC-SHA256 under the server's secret key), so that the same
    worker arriving again is still refused, what kind of run it was, and how many rows
    went. Nothing in it names the worker; their payout calls point here
    (``payout_call.deletion_id``)."""

    __tablename__ = "deletion"
    __table_args__ = (Index("ix_deletion_worker", "mode", "worker_hash"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    deleted_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    worker_hash: Mapped[str] = mapped_column(String(64))
    mode: Mapped[str] = mapped_column(String(16))
    source: Mapped[str] = mapped_column(String(16))
    # The study the run belonged to (the HIT, or Prolific's study), and its condition.
    hit_id: Mapped[str] = mapped_column(String(200), default="")
    condition: Mapped[str] = mapped_column(String(16))
    status: Mapped[str] = mapped_column(String(16))  # the run's status when it was deleted
    # How the request named the run: "participant" (its id) or "worker_id".
    requested_by: Mapped[str] = mapped_column(String(16))
    deleted_by: Mapped[str] = mapped_column(String(16), default="")  # token | session
    rows_removed: Mapped[int] = mapped_column(Integer)
    # Rows removed per table, and the payout calls kept without identifiers.
    rows: Mapped[dict[str, Any]] = mapped_column(JSON)


class MTurkHit(Base):
    """A HIT this server created on MTurk (``python -m app hits create`` or the dashboard),
    stored before CreateHIT is sent with its ``unique_token`` (MTurk's UniqueRequestToken):
    a create that got no answer stays ``pending`` and is retried with the same token, so it
    never makes two HITs. ``status``: pending | created | failed."""

    __tablename__ = "mturk_hit"

    id: Mapped[int] = mapped_column(primary_key=True)
    # MTurk's ids, once it answered.
    hit_id: Mapped[str | None] = mapped_column(String(64), unique=True, nullable=True)
    hit_type_id: Mapped[str | None] = mapped_column(String(64), nullable=True)
    # MTurk's sandbox endpoint rather than the live one.
    sandbox: Mapped[bool] = mapped_column(Boolean, default=False)
    status: Mapped[str] = mapped_column(String(16), default="pending")
    title: Mapped[str] = mapped_column(String(200))
    url: Mapped[str] = mapped_column(String(2000))
    reward: Mapped[str] = mapped_column(String(16))  # USD, as MTurk takes it: "1.50"
    max_assignments: Mapped[int] = mapped_column(Integer)
    # The workers of earlier studies kept out (0 without --exclude-previous).
    exclude_previous: Mapped[bool] = mapped_column(Boolean, default=False)
    excluded_workers: Mapped[int] = mapped_column(Integer, default=0)
    # CreateHIT's parameters as sent (the token included).
    request: Mapped[dict[str, Any]] = mapped_column(JSON)
    unique_token: Mapped[str] = mapped_column(String(64), unique=True)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    expires_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow, onupdate=utcnow)


class MTurkQualification(Base):
    """The qualification that keeps the workers of earlier studies out of a HIT (created
    once per endpoint, live or sandbox, and required ``DoesNotExist``)."""

    __tablename__ = "mturk_qualification"

    id: Mapped[int] = mapped_column(primary_key=True)
    sandbox: Mapped[bool] = mapped_column(Boolean, unique=True)
    qualification_type_id: Mapped[str] = mapped_column(String(64), unique=True)
    name: Mapped[str] = mapped_column(String(200))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
