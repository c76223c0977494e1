"""What researchers send, checked once for the admin API and the dashboard's forms alike:
the API reads these models from JSON or the query, the pages from their forms, so both
accept and refuse the same values with the same messages."""

from __future__ import annotations

from datetime import datetime
from decimal import Decimal
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    StringConstraints,
    ValidationInfo,
    field_validator,
)

from app.participant_schemas import storable
from app.services import debug_links, hits
from app.services.analysis import Unit
from app.services.observations import Selection
from app.services.review import MAX_BONUS, MAX_BULK
from app.services.simulated import Response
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
    # (app.services.simulated): threshold (b > 0.5, the planner's reader) or bernoulli.
    response: Response = "threshold"


class DebugLinkIn(BaseModel):
    # A JSON number (strict: not "24", not true), more than 0 and at most a week.
    hours: Annotated[
        float, Field(strict=True, gt=0, le=debug_links.MAX_LINK_HOURS, allow_inf_nan=False)
    ]


class DebugLinkOut(BaseModel):
    url: str
    expires_at: datetime


class PreviewLinkOut(BaseModel):
    condition: StudyCondition
    url: str


class PreviewLinksOut(BaseModel):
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


class HitCost(BaseModel):
    reward: str
    assignments: int
    fee_rate: str
    fee_per_assignment: str
    rewards: str
    fees: str
    total: str


class HitQuoteOut(BaseModel):
    """What a create would send and cost, nothing sent."""

    cost: HitCost
    url: str | None
    url_error: str | None
    sandbox: bool
    exclude_previous: bool
    # How many earlier workers would get the exclusion qualification.
    excluded_workers: int
    qualifications: list[dict[str, Any]]


class HitOut(BaseModel):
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


class HitCreatedOut(BaseModel):
    hit: HitOut
    cost: HitCost
    note: str
    excluded_workers: int


class HitListOut(BaseModel):
    sandbox: bool
    credentials: bool
    error: str | None
    hits: list[HitOut]
