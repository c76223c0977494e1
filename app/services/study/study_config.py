"""The study's texts and links (consent, instructions, comprehension check, completion)
and its design (the conditions it runs, probes on or off).

The defaults ship in ``app/study_config.json``; ``CALIB_STUDY_CONFIG`` names another
file of the same shape. The canonical JSON's sha256 is recorded with every participant,
so the analysis knows which texts each participant saw. ``serve`` stores the config it
runs with the study (:func:`stored_study_config` reads it back): every researcher's
page and route takes the study's conditions from there.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

from sqlalchemy import Connection, select
from sqlalchemy.orm import Session

from app.models import Study
from app.vocabulary import ADAPTIVE, CONDITIONS, STUDY_CONDITIONS, STUDY_ID, StudyCondition

DEFAULT_STUDY_CONFIG = Path(__file__).resolve().parents[2] / "study_config.json"
# A Prolific code as it goes into the completion URL's query.
PROLIFIC_CODE = re.compile(r"[A-Za-z0-9_-]{1,64}")


# The speeder threshold when the config has no ``quality.min_minutes``.
DEFAULT_MIN_MINUTES = 5.0


class StudyConfigError(ValueError):
    pass


@dataclass(frozen=True)
class BonusBlock:
    """The config's ``bonus`` block as given (checked by :func:`_verify`); what it pays is
    the review's rule (app/services/review/review.py)."""

    per_point: float = 0.0
    max: float | None = None
    reward: float = 0.0
    currency: str = "USD"
    reason: str | None = None


@dataclass(frozen=True)
class StudyConfig:
    data: dict[str, Any]
    hash: str

    @property
    def questions(self) -> list[dict[str, Any]]:
        """The comprehension check without its answers."""
        return [
            {"id": q["id"], "text": q["text"], "choices": list(q["choices"])}
            for q in self.data["comprehension"]
        ]

    def wrong_answers(self, answers: Mapping[str, str]) -> list[str]:
        """Ids of the questions not answered right (missing answers count as wrong)."""
        return [q["id"] for q in self.data["comprehension"] if answers.get(q["id"]) != q["answer"]]

    def question_choices(self) -> dict[str, list[str]]:
        return {q["id"]: list(q["choices"]) for q in self.data["comprehension"]}

    @property
    def prolific_code(self) -> str:
        return str(self.data["prolific"]["completion_code"])

    @property
    def has_example_prolific_code(self) -> bool:
        """Whether the Prolific completion code is still the shipped config's example: a
        code anyone can read here, which Prolific would accept as proof of completion."""
        return self.prolific_code == load_study_config(None).prolific_code

    @property
    def prolific_screen_out_code(self) -> str | None:
        """The code a participant screened out (the comprehension check failed as often as
        it is offered) returns to Prolific with; None: the study has none."""
        code = self.data.get("prolific", {}).get("screen_out_code")
        return None if code is None else str(code)

    def prolific_url(self, code: str) -> str:
        return str(self.data["prolific"]["completion_url"]).replace("{code}", code)

    @property
    def conditions(self) -> tuple[StudyCondition, ...]:
        """The conditions assignment balances, and that every researcher's page counts,
        tests and draws: the paper's three unless the config says otherwise
        (``"adaptive"`` adds the live-planned condition, section 9). In the vocabulary's
        order whatever order the config lists them in, so that the pairs are named, and
        the bars drawn, as in the paper (``belief_vs_static``, ..., then adaptive's)."""
        configured = set(self.data.get("conditions") or CONDITIONS)
        return tuple(c for c in STUDY_CONDITIONS if c in configured)

    @property
    def probes(self) -> bool:
        """Whether every condition gets the probe steps (the adaptive condition always
        has them)."""
        return bool(self.data.get("probes", False))

    def probe_steps(self, condition: str, demos_per_robot: int) -> int:
        """The probe steps per robot of a participant in ``condition``."""
        if condition == ADAPTIVE or self.probes:
            return max(0, demos_per_robot - 1)
        return 0

    @property
    def traversal_draws(self) -> int | None:
        """How many of each robot's traversal pool draws participants are given: the
        pool's first so many (section 10); None (the default): every draw of the bundle."""
        value = self.data.get("traversal_draws")
        return None if value is None else int(value)

    def design(self) -> dict[str, Any]:
        """Which design runs: the conditions balanced and whether probes are on."""
        return {"conditions": list(self.conditions), "probes": self.probes}

    @property
    def min_minutes(self) -> float:
        """The speeder threshold (``quality.min_minutes``, minutes from consent to
        completion): quality flags, recruitment targets and the dashboard use it."""
        quality = self.data.get("quality") or {}
        value = quality.get("min_minutes") if isinstance(quality, Mapping) else None
        if isinstance(value, int | float) and not isinstance(value, bool) and value > 0:
            return float(value)
        return DEFAULT_MIN_MINUTES

    @property
    def bonus(self) -> BonusBlock:
        block = self.data.get("bonus") or {}
        if not isinstance(block, Mapping):
            return BonusBlock()
        top = block.get("max")
        return BonusBlock(
            per_point=float(block.get("per_point", 0) or 0),
            max=None if top is None else float(top),
            reward=float(block.get("reward", 0) or 0),
            currency=str(block.get("currency", "USD")),
            reason=str(block["reason"]) if block.get("reason") else None,
        )

    @property
    def min_window(self) -> dict[str, int]:
        window = self.data.get("min_window") or {}
        return {"width": int(window.get("width", 960)), "height": int(window.get("height", 480))}


def stored_study_config(db: Session | Connection) -> StudyConfig:
    """The study config stored with the study: the one ``serve`` runs (it stores it with
    the stimuli before the workers start), or, before anything is stored, an empty one,
    which is the paper's design."""
    row = db.execute(select(Study.config, Study.config_hash).where(Study.id == STUDY_ID)).first()
    if row is None:
        return StudyConfig(data={}, hash="")
    return StudyConfig(data=dict(row.config or {}), hash=row.config_hash or "")


def canonical_hash(data: Mapping[str, Any]) -> str:
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return hashlib.sha256(text.encode()).hexdigest()


def _verify(data: Any, path: Path) -> None:
    def fail(message: str) -> None:
        raise StudyConfigError(f"study config {path}: {message}")

    if not isinstance(data, dict):
        fail("expected a JSON object")
    for key in ("title", "description", "consent", "comprehension", "prolific"):
        if key not in data:
            fail(f"missing {key!r}")
    ids = set()
    for q in data["comprehension"]:
        if not {"id", "text", "choices", "answer"} <= set(q):
            fail("each comprehension question needs id, text, choices and answer")
        if q["answer"] not in q["choices"]:
            fail(f"question {q['id']!r}: the answer is not one of its choices")
        ids.add(q["id"])
    if len(ids) != len(data["comprehension"]):
        fail("comprehension question ids must be unique")
    for key in ("completion_code", "completion_url"):
        if not data["prolific"].get(key):
            fail(f"prolific.{key} is missing")
    screen_out = data["prolific"].get("screen_out_code")
    if screen_out is not None:
        if not isinstance(screen_out, str) or not PROLIFIC_CODE.fullmatch(screen_out):
            fail(
                "prolific.screen_out_code must be 1 to 64 letters, digits, '_' or '-' "
                f"(or absent), got {screen_out!r}"
            )
        if screen_out == data["prolific"]["completion_code"]:
            fail("prolific.screen_out_code must differ from prolific.completion_code")
    conditions = data.get("conditions", list(CONDITIONS))
    if (
        not isinstance(conditions, list)
        or not conditions
        or len(set(conditions)) != len(conditions)
        or any(c not in STUDY_CONDITIONS for c in conditions)
    ):
        fail(f"conditions must be a list of distinct names from {list(STUDY_CONDITIONS)}")
    if not isinstance(data.get("probes", False), bool):
        fail("probes must be true or false")
    draws = data.get("traversal_draws")
    if draws is not None and (isinstance(draws, bool) or not isinstance(draws, int) or draws < 1):
        fail(f"traversal_draws must be an integer of at least 1 (or absent), got {draws!r}")
    quality = data.get("quality", {})
    if not isinstance(quality, dict):
        fail("quality must be an object")
    minutes = quality.get("min_minutes", 5)
    if isinstance(minutes, bool) or not isinstance(minutes, int | float) or not minutes > 0:
        fail("quality.min_minutes must be a number of minutes above 0")
    bonus = data.get("bonus", {})
    if not isinstance(bonus, dict):
        fail("bonus must be an object")
    for key in ("per_point", "max", "reward"):
        value = bonus.get(key, 0)
        if key == "max" and value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, int | float) or not 0 <= value <= 100:
            fail(f"bonus.{key} must be a number from 0 to 100")
    for key in ("currency", "reason"):
        if key in bonus and not (isinstance(bonus[key], str) and 0 < len(bonus[key]) <= 500):
            fail(f"bonus.{key} must be a text of 1 to 500 characters")


@lru_cache(maxsize=8)
def _load(path: Path, mtime_ns: int) -> StudyConfig:
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise StudyConfigError(f"cannot read the study config {path}: {exc}") from exc
    _verify(data, path)
    return StudyConfig(data=data, hash=canonical_hash(data))


def load_study_config(path: Path | None = None) -> StudyConfig:
    path = Path(path or DEFAULT_STUDY_CONFIG)
    try:
        mtime = path.stat().st_mtime_ns
    except OSError as exc:
        raise StudyConfigError(f"cannot read the study config {path}: {exc}") from exc
    return _load(path, mtime)
