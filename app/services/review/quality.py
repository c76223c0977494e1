"""What the researcher checks before paying or analysing (docs/protocol.md, section 7): each
step's start and end on the server's clock, and quality flags computed from the stored
times and answers.

Flags inform; nothing here excludes anyone. Everything is computed for many participants
at once, with a fixed number of queries (aggregated in SQL per participant, in chunks of
ids), never a query per participant.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.models import Event, GameMove, InstructionAttempt
from app.services.analysis.observations import answers_of, game_reward, ground_truth
from app.services.participant.flow import step_at
from app.services.study.study_config import DEFAULT_MIN_MINUTES, StudyConfig
from app.vocabulary import LIKERT_ITEMS, ROBOTS
from planner.metrics import iou_from_counts

# -- step timings ----------------------------------------------------------------------------


@dataclass(frozen=True)
class StepTime:
    """One step a participant reached: when it began and, unless it is the current step,
    when it ended (server time)."""

    index: int
    kind: str
    robot: str | None
    started_at: datetime
    finished_at: datetime | None

    @property
    def seconds(self) -> float | None:
        if self.finished_at is None:
            return None
        return (self.finished_at - self.started_at).total_seconds()

    def to_dict(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "kind": self.kind,
            "robot": self.robot,
            "started_at": self.started_at.isoformat(),
            "finished_at": self.finished_at.isoformat() if self.finished_at else None,
            "seconds": self.seconds,
        }


def step_times(
    consent_at: datetime, step_events: Iterable[tuple[Mapping[str, Any], datetime]]
) -> list[StepTime]:
    """The steps reached, from the ``step`` events' ``data`` (``completed`` and ``next``,
    STEP dicts) and times, in the order they were stored. The instructions begin at
    consent; each step change ends one step and begins the next; the last step reached
    has no end."""
    out: list[StepTime] = []
    index, kind, robot, started = 0, "instructions", None, consent_at
    for data, at in step_events:
        done, nxt = data.get("completed") or {}, data.get("next") or {}
        out.append(
            StepTime(
                int(done.get("index", index)),
                str(done.get("kind", kind)),
                done.get("robot", robot),
                started,
                at,
            )
        )
        index = int(nxt.get("index", out[-1].index + 1))
        kind, robot, started = str(nxt.get("kind", "")), nxt.get("robot"), at
    out.append(StepTime(index, kind, robot, started, None))
    return out


# -- quality flags ---------------------------------------------------------------------------

MAX_FAILED_ATTEMPTS = 2
MAX_HIDDEN_S = 10.0
MIN_GAME_S = 5.0

# The flags, in the order they are listed, with what each means (the data dictionary's
# and the dashboard's words).
FLAGS: dict[str, str] = {
    "speeder": "completed in under the study config's quality.min_minutes (default 5) from "
    "consent to done",
    "quiz_retries": f"more than {MAX_FAILED_ATTEMPTS} failed comprehension attempts",
    "hidden_during_demos": f"the page was hidden for more than {MAX_HIDDEN_S:g} s in total "
    "during the calibration steps (page_hidden to page_visible events)",
    "all_or_none": "an estimate selected every query point of a robot, or none",
    "straightline": f"all {len(LIKERT_ITEMS) * len(ROBOTS)} Likert answers ({len(LIKERT_ITEMS)} "
    f"items x {len(ROBOTS)} robots) are the same value",
    "fast_game": f"a game took under {MIN_GAME_S:g} s from its first move to its last",
}
IN_CHUNK = 500


def min_minutes(study_config: Mapping[str, Any] | None) -> float:
    """The speeder threshold of a stored study config (:attr:`StudyConfig.min_minutes`:
    ``quality.min_minutes``, else 5)."""
    return StudyConfig(data=dict(study_config or {}), hash="").min_minutes


@dataclass(frozen=True)
class Flag:
    name: str
    reason: str

    def to_dict(self) -> dict[str, str]:
        return {"name": self.name, "reason": self.reason}


@dataclass(frozen=True)
class Quality:
    """One participant's flags (each with why it fired) and headline numbers."""

    flags: tuple[Flag, ...]
    minutes: float | None  # consent to completion, or to the last request
    iou: float | None  # mean over the robots with an estimate
    reward: float | None  # sum over the robots whose game is over

    @property
    def names(self) -> list[str]:
        return [f.name for f in self.flags]


def minutes_of(p: Any) -> float | None:
    """Consent to completion, or to the last request of one not completed (minutes)."""
    end = p.completed_at or p.last_seen_at
    if p.consent_at is None or end is None:
        return None
    return (end - p.consent_at).total_seconds() / 60.0


def _chunks(ids: Sequence[int]) -> Iterator[list[int]]:
    ordered = sorted(set(ids))
    for i in range(0, len(ordered), IN_CHUNK):
        yield ordered[i : i + IN_CHUNK]


def _is_calibration(robot_order: Sequence[str], index: Any, probes: int = 0) -> bool:
    try:
        return step_at(robot_order, int(index), probes).kind == "calibration"
    except (TypeError, ValueError):
        return False


def hidden_seconds(
    robot_order: Sequence[str],
    events: Iterable[tuple[str, Any, datetime]],
    last_seen_at: datetime | None,
    probes: int = 0,
) -> float:
    """Seconds the page was hidden during calibration steps, from ``(kind, step, time)``
    page events in order: each ``page_hidden`` lasts until the next ``page_visible`` and
    counts for the step it was tagged with; one never followed by a ``page_visible``
    lasts until the participant's last request."""
    total = 0.0
    since: datetime | None = None
    step: Any = None
    for kind, tag, at in events:
        if kind == "page_hidden" and since is None:
            since, step = at, tag
        elif kind == "page_visible" and since is not None:
            if _is_calibration(robot_order, step, probes):
                total += max(0.0, (at - since).total_seconds())
            since = None
    hidden_at_end = since is not None and last_seen_at is not None
    if hidden_at_end and _is_calibration(robot_order, step, probes):
        assert since is not None and last_seen_at is not None
        total += max(0.0, (last_seen_at - since).total_seconds())
    return total


def assess(
    session: Session, people: Sequence[Any], min_minutes: float = DEFAULT_MIN_MINUTES
) -> dict[int, Quality]:
    """Flags and headline numbers of ``people`` (rows with ``id``, ``public_id``,
    ``status``, ``stimulus_set_id``, ``robot_order``, ``consent_at``, ``completed_at``,
    ``last_seen_at``), per participant id. A fixed number of queries per 500 people."""
    if not people:
        return {}
    ids = [p.id for p in people]
    truth = ground_truth(session, {p.stimulus_set_id for p in people})
    answers = answers_of(session, people, truth)
    failed: dict[int, int] = {}
    page_events: dict[int, list[tuple[str, Any, datetime]]] = defaultdict(list)
    game_times: dict[tuple[int, str], tuple[datetime, datetime]] = {}
    for chunk in _chunks(ids):
        for pid, n in session.execute(
            select(InstructionAttempt.participant_id, func.count())
            .where(
                InstructionAttempt.participant_id.in_(chunk),
                InstructionAttempt.passed.is_(False),
            )
            .group_by(InstructionAttempt.participant_id)
        ):
            failed[pid] = int(n)
        for pid, kind, data, at in session.execute(
            select(Event.participant_id, Event.kind, Event.data, Event.created_at)
            .where(Event.participant_id.in_(chunk), Event.kind.in_(("page_hidden", "page_visible")))
            .order_by(Event.participant_id, Event.id)
        ):
            page_events[pid].append((kind, (data or {}).get("step"), at))
        for pid, robot, first, last in session.execute(
            select(
                GameMove.participant_id,
                GameMove.robot,
                func.min(GameMove.created_at),
                func.max(GameMove.created_at),
            )
            .where(GameMove.participant_id.in_(chunk))
            .group_by(GameMove.participant_id, GameMove.robot)
        ):
            game_times[(pid, robot)] = (first, last)

    out: dict[int, Quality] = {}
    for p in people:
        flags: list[Flag] = []
        order = list(p.robot_order or [])
        minutes = minutes_of(p)
        completed = p.status == "completed" and p.completed_at is not None
        if completed and minutes is not None and minutes < min_minutes:
            flags.append(
                Flag("speeder", f"consent to done in {minutes:.1f} min, under {min_minutes:g}")
            )
        n_failed = int(failed.get(p.id, 0))
        if n_failed > MAX_FAILED_ATTEMPTS:
            flags.append(
                Flag(
                    "quiz_retries",
                    f"{n_failed} failed comprehension attempts (more than {MAX_FAILED_ATTEMPTS})",
                )
            )
        hidden = hidden_seconds(
            order, page_events.get(p.id, ()), p.last_seen_at, getattr(p, "probe_steps", 0) or 0
        )
        if hidden > MAX_HIDDEN_S:
            flags.append(
                Flag(
                    "hidden_during_demos",
                    f"page hidden {hidden:.0f} s during the demonstrations "
                    f"(more than {MAX_HIDDEN_S:g} s)",
                )
            )
        robots_truth = truth.get(p.stimulus_set_id, {})
        given = answers.get(p.id, {})
        ious: list[float] = []
        rewards: list[float] = []
        extremes: list[str] = []
        fast: list[str] = []
        ratings: list[int | None] = []
        for robot in order:
            known, a = robots_truth.get(robot), given.get(robot)
            if known is None or a is None:
                ratings += [None] * len(LIKERT_ITEMS)
                continue
            ratings += list(a.ratings)
            n_queries = len(known.query_points)
            if a.n_selected is not None and a.n_hit is not None:
                ious.append(iou_from_counts(a.n_hit, a.n_selected, len(known.reachable_queries)))
                if a.n_selected == 0:
                    extremes.append(f"robot {robot}: selected none of the {n_queries} points")
                elif a.n_selected >= n_queries:
                    extremes.append(f"robot {robot}: selected all {n_queries} points")
            reward = game_reward(known.objects, a.moves) if a.moves else None
            if reward is not None:
                rewards.append(reward)
                times = game_times.get((p.id, robot))
                if times is not None:
                    seconds = (times[1] - times[0]).total_seconds()
                    if seconds < MIN_GAME_S:
                        fast.append(f"robot {robot}: first move to last in {seconds:.1f} s")
        if extremes:
            flags.append(Flag("all_or_none", "; ".join(extremes)))
        answered = [v for v in ratings if v is not None]
        if (
            len(order) == len(ROBOTS)
            and len(answered) == len(LIKERT_ITEMS) * len(ROBOTS)
            and len(set(answered)) == 1
        ):
            flags.append(
                Flag("straightline", f"all {len(answered)} Likert answers are {answered[0]}")
            )
        if fast:
            flags.append(
                Flag("fast_game", "; ".join(fast) + f" (under {MIN_GAME_S:g} s)"),
            )
        out[p.id] = Quality(
            flags=tuple(flags),
            minutes=minutes,
            iou=math.fsum(ious) / len(ious) if ious else None,
            reward=math.fsum(rewards) if rewards else None,
        )
    return out
