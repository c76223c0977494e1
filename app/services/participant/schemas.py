"""Request bodies of the participant API (docs/protocol.md, section 3). Unknown keys are refused."""

from __future__ import annotations

import math
import re
from typing import Annotated, Literal
from urllib.parse import urlsplit

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    StrictInt,
    ValidationInfo,
    field_validator,
    model_validator,
)

from app.vocabulary import Mode, Source, StudyCondition

PREVIEW_ASSIGNMENT = "ASSIGNMENT_ID_NOT_AVAILABLE"
MTURK_SUBMIT_HOSTS = frozenset({"www.mturk.com", "workersandbox.mturk.com"})
MTURK_SANDBOX_SUBMIT = "https://workersandbox.mturk.com"
# MTurk's and Prolific's IDs are letters and digits (Prolific's hex, MTurk's upper case);
# the page's own IDs for direct participants add "-".
PLATFORM_ID = re.compile(r"[A-Za-z0-9_-]{1,64}")


class Body(BaseModel):
    model_config = ConfigDict(extra="forbid")


def storable(value: str) -> str:
    """Text every database stores as given: no NUL (PostgreSQL refuses it), valid UTF-8."""
    if "\x00" in value:
        raise ValueError("must not contain NUL characters")
    try:
        value.encode("utf-8")
    except UnicodeEncodeError:
        raise ValueError("must be valid Unicode text") from None
    return value


class SessionCreate(Body):
    # The source first: the IDs' checks depend on it.
    source: Source
    mode: Mode
    worker_id: str = Field(max_length=200)
    assignment_id: str = Field(default="", max_length=200, validate_default=True)
    hit_id: str = Field(default="", max_length=200, validate_default=True)
    consent: Literal[True]
    turk_submit_to: str | None = Field(default=None, max_length=500)
    # The signed debug link (``/study?debug=TOKEN``) that allows mode debug in production.
    debug_link: str | None = Field(default=None, max_length=500)
    # Pilots (mode debug) may choose their condition; everyone else is assigned one.
    condition: StudyCondition | None = None

    @field_validator("assignment_id")
    @classmethod
    def _not_preview(cls, value: str) -> str:
        if value.strip() == PREVIEW_ASSIGNMENT:
            raise ValueError("a HIT preview cannot start the study; accept the HIT first")
        return value

    @field_validator("worker_id", "assignment_id", "hit_id")
    @classmethod
    def _platform_id(cls, value: str, info: ValidationInfo) -> str:
        value = value.strip()
        if info.field_name != "worker_id" and value == "":
            # A direct participant has no assignment or HIT; MTurk and Prolific always
            # give one (Prolific's SESSION_ID and STUDY_ID).
            source = info.data.get("source")
            if source in ("mturk", "prolific"):
                raise ValueError(f"is required for {source} participants")
            return value
        if not PLATFORM_ID.fullmatch(value):
            raise ValueError(
                "must be 1 to 64 letters, digits, '_' or '-' (as MTurk's and Prolific's IDs are)"
            )
        return value

    @field_validator("turk_submit_to")
    @classmethod
    def _mturk_host(cls, value: str | None) -> str | None:
        if value is None or value == "":
            return None
        parts = urlsplit(value)
        if parts.scheme != "https" or parts.hostname not in MTURK_SUBMIT_HOSTS:
            raise ValueError("must be https://www.mturk.com or https://workersandbox.mturk.com")
        return f"https://{parts.hostname}"

    @model_validator(mode="after")
    def _condition_only_for_debug(self) -> SessionCreate:
        if self.condition is not None and self.mode != "debug":
            raise ValueError("only debug runs may choose their condition")
        return self


class InstructionsAnswer(Body):
    answers: dict[Annotated[str, Field(max_length=64)], Annotated[str, Field(max_length=500)]]


class ViewReport(Body):
    demo_index: StrictInt = Field(ge=0)
    duration_ms: float = Field(ge=0, le=3_600_000)

    @field_validator("duration_ms")
    @classmethod
    def _finite(cls, value: float) -> float:
        if not math.isfinite(value):
            raise ValueError("must be a finite number")
        return value


class EstimateAnswer(Body):
    selected: list[StrictInt] = Field(max_length=1000)


class MoveRequest(Body):
    object_id: str = Field(min_length=1, max_length=64)

    @field_validator("object_id")
    @classmethod
    def _storable(cls, value: str) -> str:
        return storable(value)


Likert = Annotated[StrictInt, Field(ge=1, le=7)]


class Ratings(Body):
    reachability: Likert
    predictability: Likert
    reliability: Likert
    trust: Likert


class SurveyAnswer(Body):
    ratings: Ratings


class DemographicsAnswer(Body):
    age: StrictInt | None = Field(default=None, ge=0, le=130)
    gender: str | None = Field(default=None, max_length=200)
    feedback: str | None = Field(default=None, max_length=10_000)

    @field_validator("gender", "feedback")
    @classmethod
    def _blank_is_none(cls, value: str | None) -> str | None:
        if value is None:
            return None
        value = storable(value).strip()
        return value or None


class ClientEvent(Body):
    kind: Literal["page_hidden", "page_visible", "window_resized", "error_shown"]
    # Small facts only (a window size, a message); the page sends nothing else.
    data: dict[
        Annotated[str, Field(max_length=32)],
        Annotated[str, Field(max_length=300)] | StrictInt | float | bool | None,
    ] = Field(default_factory=dict, max_length=8)

    @field_validator("data")
    @classmethod
    def _storable_text(cls, value: dict[str, object]) -> dict[str, object]:
        for key, item in value.items():
            storable(key)
            if isinstance(item, str):
                storable(item)
            elif isinstance(item, float) and not math.isfinite(item):
                raise ValueError(f"{key} must be a finite number")
        return value
