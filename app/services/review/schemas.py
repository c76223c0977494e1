"""The admin API's models of the researcher's side: the overview, the participants and
one participant's detail, the live monitor, review and payouts, deletions, debug and
preview links, the exports' dictionary, the stimuli overview (``app/schemas.py`` has
their base)."""

from __future__ import annotations

from datetime import datetime
from decimal import Decimal
from typing import Annotated, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    Field,
    RootModel,
    StringConstraints,
    ValidationInfo,
    field_validator,
)

from app.schemas import Instant, Number, Out, Stored
from app.services.analysis.schemas import SimulatedFigures
from app.services.participant import debug_links
from app.services.participant.schemas import storable
from app.services.recruitment.schemas import HitExpiry
from app.services.review.review import MAX_BONUS, MAX_BULK
from app.vocabulary import Mode, StudyCondition

__all__ = [
    "BulkReviewIn",
    "DeletionIn",
    "DebugLinkIn",
    "DebugLinkOut",
    "ParticipantSort",
    "PayoutsIn",
    "ReasonIn",
    "RecruitmentIn",
    "ReviewIn",
    "SortOrder",
]


# How the participants list is ordered: by arrival, or by a computed measure.
ParticipantSort = Literal["created", "minutes", "iou", "reward"]
SortOrder = Literal["asc", "desc"]
MAX_TARGET = 100_000

Reason = Annotated[
    str,
    StringConstraints(strip_whitespace=True, min_length=1, max_length=2000),
    AfterValidator(storable),
]


class RecruitmentIn(BaseModel):
    open: bool
    target_per_condition: int | None = Field(default=None, ge=1, le=MAX_TARGET)


class ReasonIn(BaseModel):
    reason: Reason


# What a worker is shown with a rejection (MTurk's RequesterFeedback holds 1024).
ReviewReason = Annotated[
    str,
    StringConstraints(strip_whitespace=True, min_length=1, max_length=1000),
    AfterValidator(storable),
]


class ReviewIn(BaseModel):
    """A decision on a finished participant; ``bonus`` ``null``: the study config's rule."""

    decision: Literal["approve", "reject"]
    reason: ReviewReason | None = Field(default=None, validate_default=True)
    bonus: Annotated[
        Decimal | None,
        Field(ge=0, le=MAX_BONUS, decimal_places=2, allow_inf_nan=False),
    ] = None

    @field_validator("reason")
    @classmethod
    def _reason_for_rejection(cls, value: str | None, info: ValidationInfo) -> str | None:
        if value is None and info.data.get("decision") == "reject":
            raise ValueError("a rejection needs a reason (the worker is shown it)")
        return value

    @field_validator("bonus")
    @classmethod
    def _no_bonus_for_rejection(cls, value: Decimal | None, info: ValidationInfo) -> Decimal | None:
        if value and info.data.get("decision") == "reject":
            raise ValueError("a rejected participant is paid no bonus")
        return value


# A participant's public id as a body gives it: printable and short (as the path's).
PublicId = Annotated[
    str, StringConstraints(min_length=1, max_length=64, pattern=r"^[^\x00-\x1f\x7f]+$")
]


class BulkReviewIn(ReviewIn):
    """The same decision on many finished participants, all or none (``dry_run``: checked
    and weighed, nothing stored; ``send``: the batch's calls sent to the platforms once
    the decisions are stored)."""

    participant_ids: Annotated[list[PublicId], Field(min_length=1, max_length=MAX_BULK)]
    dry_run: bool = Field(default=False, strict=True)
    send: bool = Field(default=False, strict=True)


class DeletionIn(BaseModel):
    """A worker's request to have their data deleted, by the ID they took part with."""

    worker_id: Annotated[
        str,
        StringConstraints(strip_whitespace=True, min_length=1, max_length=200),
        AfterValidator(storable),
    ]


class PayoutsIn(BaseModel):
    """``send``: false (the default) only says what would be sent."""

    send: bool = Field(default=False, strict=True)
    # Pay again Prolific bulk bonuses whose pay request was never answered (after checking
    # on Prolific that they were not paid).
    repay_unconfirmed: bool = Field(default=False, strict=True)


class DebugLinkIn(BaseModel):
    # A JSON number (strict: not "24", not true), more than 0 and at most a week.
    hours: Annotated[
        float, Field(strict=True, gt=0, le=debug_links.MAX_LINK_HOURS, allow_inf_nan=False)
    ]


class DebugLinkOut(Out):
    url: str
    expires_at: datetime


class PreviewLinkOut(Out):
    condition: StudyCondition
    url: str


class PreviewLinksOut(Out):
    """One signed preview link per condition of the study (its stored config's), all
    valid until ``expires_at``."""

    links: list[PreviewLinkOut]
    expires_at: datetime


# -- participants ----------------------------------------------------------------------------


class StatusCounts(Out):
    """Participants by status (``abandoned``: active but silent longer than
    ``CALIB_ABANDON_AFTER_MINUTES``; ``excluded`` whatever their status)."""

    active: int
    completed: int
    abandoned: int
    excluded: int


class RecruitmentOut(Out):
    open: bool
    target_per_condition: int | None = Field(
        description="Completed, live, non-excluded participants wanted per condition."
    )
    completed_per_condition: dict[str, int] = Field(
        description="Every condition of the study: its completed, live, non-excluded participants."
    )
    targets_reached: bool


class OverviewOut(Out):
    mode: Mode
    n_participants: int
    by_status: StatusCounts
    by_condition: dict[str, StatusCounts] = Field(
        description="Every condition of the study (and any other participants were assigned)."
    )
    live_now: int = Field(description="Active within CALIB_ACTIVE_CUTOFF_MINUTES.")
    completion_rate: Number | None = Field(description="completed / (completed + abandoned).")
    completion_rate_note: str | None = Field(description="Why there is no completion rate.")
    median_duration_minutes: Number | None = Field(description="Consent to completion.")
    recruitment: RecruitmentOut
    modes: dict[str, int] = Field(description="Participants per mode, every mode.")


class ParticipantSummary(Out):
    participant_id: str = Field(description="The public id (as ``id``).")
    id: str
    worker_id: str
    assignment_id: str
    hit_id: str
    source: str
    mode: Mode
    condition: str
    robot_order: list[str]
    status: str = Field(description="active, completed, abandoned (active but silent).")
    stored_status: str
    slot_freed: str | None = Field(
        description="Why the condition slot was given back (Prolific's RETURNED, TIMED-OUT)."
    )
    excluded: bool
    exclusion_reason: str | None
    step_index: int
    step_total: int = Field(description="The steps of the participant's own study.")
    consent_at: Instant | None
    last_seen_at: Instant | None
    completed_at: Instant | None
    duration_minutes: Number | None = Field(description="Consent to completion.")


class ParticipantItem(ParticipantSummary):
    flags: list[str] = Field(description="The quality flags that fired, by name.")
    minutes: Number | None = Field(
        description="Consent to completion, or to the last request for one not completed."
    )
    iou: Number | None = Field(description="The mean over the robots with an estimate.")
    reward: Number | None = Field(description="The sum over the robots whose game is over.")


class ParticipantsOut(Out):
    items: list[ParticipantItem]
    total: int
    page: int
    per_page: int
    pages: int
    sort: ParticipantSort
    order: SortOrder
    flagged: bool | None


class MonitorStep(Out):
    index: int
    total: int
    kind: str
    robot: str | None
    demo: int | None = Field(
        default=None, description="With probes: the demonstration the step shows or follows."
    )


class MonitorParticipant(Out):
    participant_id: str
    condition: str
    mode: Mode
    step: MonitorStep
    seconds_on_step: Number
    last_seen: Instant
    stalled: bool = Field(description="No request for 10 minutes.")


class MonitorOut(Out):
    now: Instant
    participants: list[MonitorParticipant]


class Flag(Out):
    name: str
    reason: str = Field(description="Why the flag fired.")


class StepTime(Out):
    index: int
    kind: str
    robot: str | None
    started_at: Instant = Field(description="On the server's clock.")
    finished_at: Instant | None
    seconds: Number | None


class QueryPoint(Out):
    index: int
    x: Number
    y: Number
    reachable: bool


class Grid(Out):
    """The true reachable workspace on a coarse grid (at most 80 cells an axis)."""

    x: list[Number]
    y: list[Number]
    reachable: list[list[int]] = Field(description="1: reachable, by x then y.")


class Truth(Out):
    query_points: list[QueryPoint]
    grid: Grid


class GameObject(Out):
    id: str
    x: Number
    y: Number
    color: str
    reachable: bool


class GameMove(Out):
    round: int
    human: str
    robot: str | None


class Workspace(Out):
    x: list[Number]
    y: list[Number]


class Link(Out):
    name: str
    length: Number


class Geometry(Out):
    """What the participant's board drew of the robot."""

    name: str
    kind: str
    joint_names: list[str]
    links: list[Link]
    workspace: Workspace
    body: list[Stored] | None = Field(
        default=None, description="The fixed body's shapes seen from above."
    )


class PlayedDemo(Out):
    """A demonstration in the participant's player's shape."""

    index: int
    frames: list[list[list[Number]]] = Field(description="Per frame, the arm's drawn points.")
    ee: list[list[Number]] = Field(description="The hand's path.")
    fps: Number
    duration_s: Number


class Game(Out):
    objects: list[GameObject]
    moves: list[GameMove]
    remaining: list[str]
    done: bool
    geometry: Geometry | None
    demos: list[PlayedDemo] = Field(description="The demonstrations the participant was served.")


class ProbeAnswer(Out):
    probe: int
    selected: list[int]
    at: Instant | None


class PlannedDemoOut(Out):
    """One demonstration planned live for an adaptive participant."""

    demo_index: int
    status: str
    fallback: bool = Field(description="Belief's demonstration was served instead.")
    reason: str | None
    belief: Stored | None = Field(description="The fitted belief model it was planned from.")
    plan: Stored | None
    checks: Stored | None
    solver_status: str | None
    seconds: Number | None = Field(description="Wall time from the probe's answer.")
    solver_seconds: Number | None
    config_hash: str | None
    attempts: int | None
    created_at: Instant | None
    planned_at: Instant | None
    probe: ProbeAnswer | None = Field(description="The probe it followed.")
    demo: PlayedDemo | None = Field(description="The demonstration served.")


class RobotDetail(Out):
    robot: str
    position: int = Field(description="1 for the participant's first robot.")
    draw: int | None = Field(description="Traversal: the draw of the robot's pool shown.")
    draw_seed: int | None
    selected: list[int] = Field(description="The query points the estimate selected.")
    reachable_queries: list[int] | None
    n_queries: int | None
    iou: Number | None
    reward: Number | None
    truth: Truth | None = Field(description="The ground truth of the participant's stimulus set.")
    game: Game
    probes: list[ProbeAnswer]
    planned_demos: list[PlannedDemoOut] = Field(description="Adaptive participants only.")
    ratings: dict[str, int] = Field(description="The Likert answers by item.")
    views: int = Field(description="Demonstration views.")


class TimelineEntry(Out):
    at: Instant | None
    kind: str
    robot: str | None
    data: Stored = Field(description="What was stored with it; its keys depend on ``kind``.")


class DemographicsOut(Out):
    age: int | None
    gender: str | None
    feedback: str | None


class ExclusionEntry(Out):
    """An ``excluded`` or ``included`` event."""

    at: Instant | None
    kind: str
    reason: str | None = None
    by: str | None = None
    previously_excluded: bool | None = None


class BonusRuleOut(Out):
    per_point: Number
    currency: str
    max: Number
    reason: str
    reward: Number = Field(description="The study's base reward.")


class SentDecision(Out):
    action: str
    status: str
    platform: str


class ReviewOut(Out):
    """A participant's review; without one, only ``decision`` (null), ``rule``, ``locked``."""

    decision: Literal["approve", "reject"] | None
    reason: str | None = None
    bonus: str | None = Field(default=None, description="An amount, as text.")
    bonus_cents: int | None = None
    bonus_from_rule: bool | None = None
    currency: str | None = None
    reviewed_at: Instant | None = None
    reviewed_by: str | None = None
    rule: BonusRuleOut
    rule_bonus: str | None = Field(
        default=None, description="A finished participant: what the study's rule pays them."
    )
    reward: Number | None = Field(default=None, description="A finished participant's reward.")
    locked: bool = Field(description="The decision was sent and can no longer change.")
    sent: SentDecision | None = None


class ReviewSetOut(ReviewOut):
    id: str


class ParticipantDetailOut(Out):
    participant: ParticipantSummary
    flags: list[Flag]
    minutes: Number | None
    iou: Number | None
    reward: Number | None
    steps: list[StepTime]
    completion_code: str | None
    user_agent: str | None
    stimulus_set_id: int | None
    robots: list[RobotDetail]
    demographics: DemographicsOut | None
    instruction_attempts: int
    timeline: list[TimelineEntry]
    exclusions: list[ExclusionEntry]
    review: ReviewOut


class ExclusionOut(Out):
    id: str
    excluded: bool
    exclusion_reason: str | None
    history: list[ExclusionEntry]


# -- review and payouts ----------------------------------------------------------------------


class PayoutCallOut(Out):
    """One call a payouts run makes (or a participant it leaves out, with why)."""

    participant_id: str
    platform: str
    action: str
    worker_id: str
    assignment_id: str
    amount: str | None
    state: str = Field(
        description="to_send, retry, sent, unconfirmed, in_progress, skipped; once sent "
        "failed or pending."
    )
    note: str
    call_id: int | None
    mode: Mode


class BulkResult(Out):
    id: str
    worker_id: str
    source: str
    mode: Mode
    state: Literal["recorded", "unchanged"]
    decision: Literal["approve", "reject"]
    bonus: str
    bonus_cents: int
    bonus_from_rule: bool
    reward: str
    due: str = Field(description="Reward and bonus due.")
    due_cents: int
    locked: bool
    calls: list[PayoutCallOut]


class BulkTotals(Out):
    participants: int
    to_pay: int
    reward: str
    bonus: str
    total: str
    currency: str


class BulkReviewOut(Out):
    results: list[BulkResult]
    totals: BulkTotals
    dry_run: bool
    sent: bool


class PayoutStatus(Out):
    reviewed: dict[str, int] = Field(description="Decisions stored, approve and reject.")
    calls: dict[str, dict[str, int]] = Field(description="Calls by action, then status.")
    hit_expiry: list[HitExpiry] = Field(description="The latest HIT expiries.")


class PayoutsOut(Out):
    calls: list[PayoutCallOut]
    counts: dict[str, int] = Field(description="Calls by state.")
    status: PayoutStatus
    sent: bool | None = Field(default=None, description="POST only: whether it sent.")


# -- deletions -------------------------------------------------------------------------------


class DeletedRun(Out):
    id: str
    deletion_id: int
    deleted_at: Instant
    mode: Mode
    rows_removed: int
    rows: dict[str, int] = Field(
        description="Rows removed per table, and ``payout_call_kept`` (calls kept, unlinked)."
    )


class DeletedOut(Out):
    deleted: list[DeletedRun]


class DeletionAudit(Out):
    deletion_id: int
    deleted_at: Instant
    mode: str
    source: str | None
    condition: str | None
    status: str | None
    requested_by: str = Field(description="participant or worker_id.")
    rows_removed: int


class DeletionsOut(Out):
    total: int
    latest: list[DeletionAudit]


# -- exports, stimuli, pilot -----------------------------------------------------------------


class DictionaryColumn(Out):
    name: str
    type: str
    description: str


class DictionaryTable(Out):
    description: str
    columns: list[DictionaryColumn]


class StimulusDemo(PlayedDemo):
    target: list[Number] | None
    simulated_iou_after: Number | None


class Played(Out):
    demos: list[StimulusDemo]
    beliefs: list[list[list[Number]]] = Field(
        description="The simulated belief on the coarse grid after each demonstration."
    )
    grid_iou_after: list[Number]


class StimulusDraw(Played):
    draw: int
    seed: int | None
    simulated: SimulatedFigures | None
    percentile: dict[str, Number] | None


class ShownCondition(Played):
    seed: int | None
    simulated: SimulatedFigures | None
    draws: list[StimulusDraw] | None = None
    reference: Stored | None = Field(default=None, description="The reference seeds' figures.")
    pool: Stored | None = Field(default=None, description="The pool's figures and its check.")
    simulated_iou_mean: list[Number] | None = None
    simulated_iou_se: list[Number] | None = None
    shown_as: str | None = Field(default=None, description="Adaptive: the condition shown.")
    note: str | None = None


class FigureRow(Out):
    condition: str
    draw: int | None
    seed: int | None
    iou: Number | None
    iou_queries: Number | None
    reward: Number | None
    percentile_iou: Number | None
    percentile_iou_queries: Number | None
    percentile_reward: Number | None


class StimulusRobot(Out):
    kind: str
    workspace: Workspace
    grid: Grid
    query_points: list[QueryPoint]
    objects: list[GameObject]
    conditions: dict[str, ShownCondition]
    figures: list[FigureRow]


class BeliefModelOut(Out):
    kind: str
    gamma: Number
    d0: Number
    weight: Number
    prior: Number


class StimuliOut(Out):
    content_hash: str
    schema_: str = Field(alias="schema")
    warnings: list[str]
    belief_model: BeliefModelOut
    robots: dict[str, StimulusRobot]
    stimulus_set_id: int


class DictionaryOut(RootModel[dict[str, DictionaryTable]]):
    """The data dictionary: per export table, its description and columns."""
