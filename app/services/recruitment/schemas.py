"""The admin API's models of recruitment: MTurk HITs (create, extend, expire, list, quote),
their expiry, Prolific's returned submissions (``app/schemas.py`` has their base)."""

from __future__ import annotations

from decimal import Decimal
from typing import Annotated

from pydantic import (
    AfterValidator,
    BaseModel,
    Field,
    StringConstraints,
    ValidationInfo,
    field_validator,
)

from app.schemas import Instant, Out
from app.services.recruitment import hits

__all__ = [
    "HitCreateIn",
    "HitExtendIn",
]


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


class HitExpiry(Out):
    hit_id: str | None
    status: str
    sandbox: bool | None
    error: str | None
    at: Instant


class FreedSlot(Out):
    participant_id: str
    slot_freed: str


class ProlificReturnsOut(Out):
    studies: list[str] = Field(description="The Prolific studies asked about.")
    listed: dict[str, int] = Field(description="Submissions listed, RETURNED and TIMED-OUT.")
    freed: list[FreedSlot]
    errors: list[str]
