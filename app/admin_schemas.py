"""What researchers send, checked once for the admin API and the dashboard's forms alike:
the API reads these models from JSON or the query, the pages from their forms, so both
accept and refuse the same values with the same messages. And what the admin API answers:
each JSON route's response model, the contract its OpenAPI schema publishes."""

from __future__ import annotations

from datetime import datetime
from decimal import Decimal
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    RootModel,
    StringConstraints,
    ValidationInfo,
    WithJsonSchema,
    field_validator,
)

from app.services.participant.schemas import storable
from app.services.analysis.analysis import Unit
from app.services.analysis.observations import Selection
from app.services.analysis.simulated import Response
from app.services.participant import debug_links
from app.services.recruitment import hits
from app.services.review.review import MAX_BONUS, MAX_BULK
from app.vocabulary import Category, Mode, Robot, StudyCondition

__all__ = [
    "AnalysisQuery",
    "BulkReviewIn",
    "Category",
    "DeletionIn",
    "DebugLinkIn",
    "DebugLinkOut",
    "HitCreateIn",
    "HitExtendIn",
    "HumanModelQuery",
    "ParticipantSort",
    "PayoutsIn",
    "PilotIn",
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


class PilotIn(BaseModel):
    n: int = Field(default=30, ge=1, le=300)
    seed: int | None = Field(default=None, ge=0, lt=2**32)
    # How the simulated participants read their belief into an estimate
    # (app.services.analysis.simulated): threshold (b > 0.5, the planner's reader) or bernoulli.
    response: Response = "threshold"


# -- responses -------------------------------------------------------------------------------
#
# What each admin route answers, as its OpenAPI schema gives it. The services build plain
# dicts; each route validates its dict against its model here, serialised without the
# optional keys the service left out (``response_model_exclude_unset``), so the JSON is the
# service's own. A key a service adds without its model is refused (a 500, which fails the
# tests), never dropped.


# A number as the service computed it: int | float keeps an int an int (a float field would
# write 2 as 2.0); JSON Schema's "number" covers both.
Number = Annotated[int | float, WithJsonSchema({"type": "number"})]
# An instant as the services write it: ISO 8601 text (``datetime.isoformat``), UTC.
Instant = Annotated[str, WithJsonSchema({"type": "string", "format": "date-time"})]
# JSON stored as given (an event's data, a planned demonstration's fit and checks, the
# stimulus bundle's statistics): its keys are the writer's, not this API's.
Stored = dict[str, Any]


class Out(BaseModel):
    """An admin answer. A key that a service returns and its model does not declare is
    kept in the answer (a researcher's page never fails on it) and fails
    tests/app/test_admin_schemas.py, which checks every answer against its schema."""

    model_config = ConfigDict(extra="allow")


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


# ``?include=partial`` also counts incomplete participants; an empty value is the default.
Include = Literal["", "partial"]


class AnalysisQuery(BaseModel):
    """Which participants an analysis covers, as the API's query and the page's URL say."""

    model_config = ConfigDict(frozen=True)

    include: Include | None = None
    mode: Mode | None = None
    # The unit of analysis: pooled (default: each participant x robot) or participant.
    unit: Unit | None = None
    # ``draw``: also traversal grouped by the draw of its pool each participant saw
    by: Literal["draw"] | None = None

    def selection(self) -> Selection:
        return Selection(mode=self.mode or "live", include_partial=self.include == "partial")

    def analysis_unit(self) -> Unit:
        return self.unit or "pooled"


class HumanModelQuery(AnalysisQuery):
    """The analysis's selection, and optionally one robot and one condition (an empty value:
    all of them)."""

    robot: Literal[Robot, ""] | None = None
    condition: Literal[StudyCondition, ""] | None = None

    def robot_name(self) -> str | None:
        return self.robot or None

    def condition_name(self) -> str | None:
        return self.condition or None


# -- HITs ------------------------------------------------------------------------------------


def _at_least_min_reward(value: Decimal) -> Decimal:
    if value < hits.MIN_REWARD:
        raise ValueError(f"must be at least {hits.MIN_REWARD} USD (MTurk's minimum reward)")
    if value > hits.MAX_REWARD:
        raise ValueError(f"must be at most {hits.MAX_REWARD} USD")
    if value != value.quantize(hits.CENT):
        raise ValueError("must be whole cents (MTurk pays no fraction of a cent)")
    return value


def _some_assignments(value: int) -> int:
    if value < 1:
        raise ValueError("must be at least 1 (a HIT with no assignments takes nobody)")
    return value


def _at_most_a_year(value: float) -> float:
    if value <= 0:
        raise ValueError("must be more than 0 hours")
    if value > hits.MAX_LIFETIME_HOURS:
        raise ValueError(
            f"must be at most {hits.MAX_LIFETIME_HOURS} hours (a year, MTurk's longest lifetime)"
        )
    return value


def _https(value: str | None) -> str | None:
    if value is not None and not value.startswith("https://"):
        raise ValueError("must be an https:// URL (MTurk frames HTTPS pages only)")
    return value


HitText = Annotated[str, StringConstraints(strip_whitespace=True, min_length=1, max_length=2000)]
Country = Annotated[str, StringConstraints(pattern=r"^[A-Z]{2}$")]


class HitCreateIn(BaseModel):
    """A HIT to create on MTurk (``python -m app hits create`` and ``POST /api/admin/hits``
    check the same): the endpoint, the reward in USD per assignment, the assignments and
    the lifetime, and the optional rest. Out of MTurk's bounds, 422 names the field."""

    sandbox: bool = Field(strict=True)
    reward: Annotated[Decimal, Field(allow_inf_nan=False), AfterValidator(_at_least_min_reward)]
    assignments: Annotated[int, AfterValidator(_some_assignments), Field(le=100_000)]
    lifetime_hours: Annotated[float, Field(allow_inf_nan=False), AfterValidator(_at_most_a_year)]
    exclude_previous: bool = False
    # The ExternalQuestion's page; unset: CALIB_PUBLIC_URL's /study.
    url: Annotated[str | None, Field(max_length=2000), AfterValidator(_https)] = None
    title: Annotated[HitText, Field(max_length=128)] = hits.DEFAULT_TITLE
    description: HitText = hits.DEFAULT_DESCRIPTION
    keywords: Annotated[str, Field(max_length=1000)] = hits.DEFAULT_KEYWORDS
    duration_minutes: int = Field(default=60, ge=1, le=hits.MAX_DURATION_MINUTES)
    auto_approve_hours: float = Field(default=72.0, ge=0, le=hits.MAX_AUTO_APPROVAL_HOURS)
    # PercentAssignmentsApproved at least this (0: no requirement).
    min_approval_rate: int = Field(default=95, ge=0, le=100)
    # The workers' countries (ISO 3166 codes; empty: anywhere).
    locales: list[Country] = Field(default_factory=lambda: ["US"], max_length=30)

    def spec(self) -> hits.HitSpec:
        return hits.HitSpec(**{**self.model_dump(), "locales": tuple(self.locales)})


class HitExtendIn(BaseModel):
    """More assignments and/or more hours before the HIT expires (at least one of them)."""

    sandbox: bool | None = Field(default=None, strict=True)
    add_assignments: int = Field(default=0, ge=0, le=100_000)
    extend_hours: float = Field(
        default=0, ge=0, le=hits.MAX_LIFETIME_HOURS, allow_inf_nan=False, validate_default=True
    )

    @field_validator("extend_hours")
    @classmethod
    def _something(cls, value: float, info: ValidationInfo) -> float:
        if not value and not info.data.get("add_assignments"):
            raise ValueError("give assignments to add, hours to extend by, or both")
        return value


class HitExpireIn(BaseModel):
    # The endpoint of a HIT this server did not create (its own HITs know theirs).
    sandbox: bool | None = Field(default=None, strict=True)


class HitCost(Out):
    reward: str
    assignments: int
    fee_rate: str
    fee_per_assignment: str
    rewards: str
    fees: str
    total: str


class Locale(Out):
    Country: str


class Qualification(Out):
    QualificationTypeId: str
    Comparator: str
    IntegerValues: list[int] | None = None
    LocaleValues: list[Locale] | None = None
    ActionsGuarded: str


class HitQuoteOut(Out):
    """What a create would send and cost, nothing sent."""

    cost: HitCost
    url: str | None
    url_error: str | None
    sandbox: bool
    exclude_previous: bool
    excluded_workers: int = Field(
        description="How many earlier workers would get the exclusion qualification."
    )
    qualifications: list[Qualification] = Field(
        description="The HIT's QualificationRequirements, as CreateHIT would send them."
    )


class HitOut(Out):
    hit_id: str
    title: str
    status: str
    reward: str | None
    max_assignments: int | None
    available: int | None
    pending: int | None
    completed: int | None
    expiration: str | None
    created_at: str | None
    sandbox: bool
    # Created by this server (stored in mturk_hit).
    recorded: bool
    error: str | None


class HitCreatedOut(Out):
    hit: HitOut
    cost: HitCost
    note: str
    excluded_workers: int


class HitListOut(Out):
    sandbox: bool
    credentials: bool
    error: str | None
    hits: list[HitOut]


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


class HitExpiry(Out):
    hit_id: str | None
    status: str
    sandbox: bool | None
    error: str | None
    at: Instant


class PayoutStatus(Out):
    reviewed: dict[str, int] = Field(description="Decisions stored, approve and reject.")
    calls: dict[str, dict[str, int]] = Field(description="Calls by action, then status.")
    hit_expiry: list[HitExpiry] = Field(description="The latest HIT expiries.")


class PayoutsOut(Out):
    calls: list[PayoutCallOut]
    counts: dict[str, int] = Field(description="Calls by state.")
    status: PayoutStatus
    sent: bool | None = Field(default=None, description="POST only: whether it sent.")


class FreedSlot(Out):
    participant_id: str
    slot_freed: str


class ProlificReturnsOut(Out):
    studies: list[str] = Field(description="The Prolific studies asked about.")
    listed: dict[str, int] = Field(description="Submissions listed, RETURNED and TIMED-OUT.")
    freed: list[FreedSlot]
    errors: list[str]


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


# -- analysis --------------------------------------------------------------------------------


class Described(Out):
    n: int
    mean: Number | None
    se: Number | None
    sd: Number | None
    median: Number | None
    note: str | None = None


class Summaries(Out):
    iou: Described
    reward: Described
    likert: dict[str, Described]


class Counted(Out):
    unit: str
    samples: int = Field(description="What the tests count: pairs, or participants.")
    participants: int
    observations: int = Field(description="Participant x robot pairs.")
    label: str


class ConditionSummaries(Summaries):
    n: Counted


class Kruskal(Out):
    H: Number | None
    p: Number | None
    df: int
    n: int
    epsilon_squared: Number | None
    note: str | None = None
    apa: str | None = None


class MannWhitney(Out):
    U: Number | None
    p: Number | None
    p_holm: Number | None
    n1: int
    n2: int
    rank_biserial: Number | None
    groups: list[str]
    median_x: Number | None = None
    median_y: Number | None = None
    note: str | None = None
    apa: str | None = None


class Compared(Out):
    kruskal: Kruskal
    pairwise: dict[str, MannWhitney] = Field(description="By ``a_vs_b``.")


class Correlation(Out):
    r: Number | None
    p: Number | None
    n: int
    df: int | None = None
    note: str | None = None
    apa: str | None = None


class AgeSummary(Out):
    median: Number | None
    min: Number | None
    max: Number | None
    n: int
    note: str | None = None


class DemographicsSummary(Out):
    n: int
    gender: dict[str, int]
    age: AgeSummary
    apa: str | None = Field(description="The APA sentence; null without participants.")


class Design(Out):
    conditions: list[str]
    probes: bool = Field(description="Every condition has the probe steps.")


class SelectionOut(Out):
    mode: Mode
    include_partial: bool
    excluded: str


class SimulatedFigures(Out):
    iou: Number | None
    iou_queries: Number | None
    reward: Number | None


class DrawStimulus(Out):
    seed: int | None
    simulated: SimulatedFigures | None
    percentile: dict[str, Number] | None = Field(description="Among the reference seeds'.")


class DrawGroup(Summaries):
    stimulus_set_id: int | None
    draw: int
    n: int
    stimulus: DrawStimulus | None


class DrawReport(Out):
    draws: list[DrawGroup]
    tests: dict[str, Kruskal] = Field(description="Per measure, across the robot's draws.")


class AnalysisOut(Out):
    n_participants: int
    n_observations: int
    unit: Unit
    n: Counted
    by_condition: dict[str, ConditionSummaries]
    by_robot_condition: dict[str, dict[str, Summaries]]
    conditions: list[str]
    tests: dict[str, Compared] = Field(description="Per measure, across the conditions.")
    correlations: dict[str, Correlation]
    tests_by_robot: dict[str, dict[str, Compared]]
    demographics: DemographicsSummary
    design: Design
    selection: SelectionOut
    by_draw: dict[str, DrawReport] | None = Field(
        default=None, description="``?by=draw``: traversal grouped by the draw seen, per robot."
    )


class FittedParameter(Out):
    estimate: Number | None
    ci95: list[Number] | None
    fixed: bool | None = None
    open_ends: list[str] | None = Field(
        default=None, description="Interval ends that reached the search's bound."
    )


class StimulusSetRef(Out):
    id: int
    content_hash: str
    planner_version: str | None


class HumanModelOut(Out):
    parameters: dict[str, FittedParameter] = Field(description="gamma, weight, d0, lapse, tau.")
    planner_config: dict[str, Number | None] = Field(
        description="The values the stimuli were planned with."
    )
    n_participants: int
    n_points: int
    log_likelihood: Number | None
    kind: str
    prior: Number
    method: str
    intervals: str
    interval_factors: dict[str, Number]
    converged: bool
    notes: list[str]
    robot: str | None
    condition: str | None
    planner_config_version: str | int | None
    stimulus_sets: list[StimulusSetRef]
    selection: SelectionOut


class PowerOut(Out):
    n_per_condition: int
    runs: int
    alpha: Number
    seed: int
    conditions: list[str]
    power: dict[str, Number] = Field(description="Per test (``measure.test``).")
    monte_carlo_se: dict[str, Number]
    seconds: Number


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


class PilotResult(Out):
    """A finished run's result; or, ``stale``, the state of a run that stopped reporting."""

    requested: int | None = None
    completed: int | None = None
    errors: list[str] | None = None
    n_errors: int | None = None
    seconds: Number | None = None
    seed: int | None = None
    stale: bool | None = None
    running: bool | None = None
    done: int | None = None
    started_at: Number | None = None
    updated_at: Number | None = None


class PilotStatusOut(Out):
    running: bool
    done: int | None = None
    requested: int | None = None
    started_at: Number | None = Field(default=None, description="Unix seconds.")
    updated_at: Number | None = None
    last: PilotResult | None = Field(default=None, description="The last run's result.")


class PilotStartedOut(PilotStatusOut):
    started: bool = Field(description="False: a pilot was running already.")


class DictionaryOut(RootModel[dict[str, DictionaryTable]]):
    """The data dictionary: per export table, its description and columns."""
