"""What researchers send, checked once for the admin API and the dashboard's forms alike:
the API reads these models from JSON or the query, the pages from their forms, so both
accept and refuse the same values with the same messages."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, StringConstraints

from app.participant_schemas import storable
from app.services import debug_links
from app.services.analysis import Unit
from app.services.observations import Selection
from app.vocabulary import Category, Condition, Mode, Robot

__all__ = [
    "AnalysisQuery",
    "Category",
    "DebugLinkIn",
    "DebugLinkOut",
    "HumanModelQuery",
    "ParticipantSort",
    "PilotIn",
    "ReasonIn",
    "RecruitmentIn",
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


class PilotIn(BaseModel):
    n: int = Field(default=30, ge=1, le=300)
    seed: int | None = Field(default=None, ge=0, lt=2**32)


class DebugLinkIn(BaseModel):
    # A JSON number (strict: not "24", not true), more than 0 and at most a week.
    hours: Annotated[
        float, Field(strict=True, gt=0, le=debug_links.MAX_LINK_HOURS, allow_inf_nan=False)
    ]


class DebugLinkOut(BaseModel):
    url: str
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

    def selection(self) -> Selection:
        return Selection(mode=self.mode or "live", include_partial=self.include == "partial")

    def analysis_unit(self) -> Unit:
        return self.unit or "pooled"

class HumanModelQuery(AnalysisQuery):
    """The analysis's selection, and optionally one robot and one condition (an empty value:
    all of them)."""

    robot: Literal[Robot, ""] | None = None
    condition: Literal[Condition, ""] | None = None

    def robot_name(self) -> str | None:
        return self.robot or None

    def condition_name(self) -> str | None:
        return self.condition or None
