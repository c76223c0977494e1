"""Test data for the researcher side: a stored stimulus set and participants with known
answers, written straight into the tables (as the participant API stores them)."""

from __future__ import annotations

import hashlib
import uuid
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

from sqlalchemy.orm import Session

from app.config import Settings
from app.db import get_sessionmaker
from app.migrate import upgrade
from app.models import (
    Demographics,
    DemoView,
    Estimate,
    Event,
    GameMove,
    Participant,
    PayoutCall,
    Rating,
    StimulusSet,
    Study,
)
from tests.support.bundle import synthetic_bundle

STRONG = {
    "admin_token": "t0k-" + "9f3a1c7e5b2d4f60a8c1e3b5d7f9a2c4",
    "admin_password": "Correct-Horse-Battery-9",
    "secret_key": "k3y-" + "1b2c3d4e5f60718293a4b5c6d7e8f901",
}
AUTH = {"Authorization": f"Bearer {STRONG['admin_token']}"}


def settings_for(database_url: str, var_dir: Path) -> Settings:
    upgrade(database_url)
    return Settings(database_url=database_url, var_dir=var_dir, **STRONG)


def store_bundle(session: Session, bundle: dict[str, Any] | None = None) -> StimulusSet:
    bundle = bundle or synthetic_bundle()
    stimulus_set = StimulusSet(
        content_hash=bundle["content_hash"],
        config_hash=bundle["config_hash"],
        planner_version=bundle["planner_version"],
        schema=bundle["schema"],
        bundle=bundle,
    )
    session.add(stimulus_set)
    session.flush()
    if session.get(Study, 1) is None:
        session.add(Study(id=1, recruitment_open=True, stimulus_set_id=stimulus_set.id))
    session.commit()
    return stimulus_set


@dataclass
class RobotAnswers:
    selected: list[int] | None = None  # None: no estimate stored
    moves: list[tuple[str, str | None]] = field(default_factory=list)
    ratings: dict[str, int] = field(default_factory=dict)


def add_participant(
    session: Session,
    stimulus_set: StimulusSet,
    *,
    condition: str = "belief",
    mode: str = "live",
    status: str = "completed",
    robots: dict[str, RobotAnswers] | None = None,
    age: int | None = 30,
    gender: str | None = "female",
    worker_id: str | None = None,
    minutes: float = 12.0,
    last_seen_minutes_ago: float = 1.0,
) -> Participant:
    now = datetime.now(UTC)
    consent = now - timedelta(minutes=minutes + last_seen_minutes_ago)
    worker = worker_id or f"W{uuid.uuid4().hex[:10].upper()}"
    robots = robots or {}
    order = list(robots) or ["A", "B", "C"]
    p = Participant(
        public_id=str(uuid.uuid4()),
        token_hash=hashlib.sha256(uuid.uuid4().bytes).hexdigest(),
        worker_id=worker,
        worker_key=worker.casefold(),
        assignment_id=f"ASSIGN-{worker}",
        hit_id="HIT1",
        source="mturk",
        mode=mode,
        condition=condition,
        robot_order=order,
        step_index=14 if status == "completed" else 3,
        status=status,
        stimulus_set_id=stimulus_set.id,
        game_seed=1234,
        consent_at=consent,
        created_at=consent,
        last_seen_at=now - timedelta(minutes=last_seen_minutes_ago),
        completed_at=(now - timedelta(minutes=last_seen_minutes_ago))
        if status == "completed"
        else None,
    )
    session.add(p)
    session.flush()
    session.add(Event(participant_id=p.id, kind="consent", data={}))
    queries = {r: len(stimulus_set.bundle["robots"][r]["query_points"]) for r in order}
    for robot, answers in robots.items():
        session.add(
            DemoView(
                participant_id=p.id, robot=robot, demo_index=0, duration_ms=1600, complete=True
            )
        )
        if answers.selected is not None:
            chosen = set(answers.selected)
            for index in range(queries[robot]):
                session.add(
                    Estimate(
                        participant_id=p.id,
                        robot=robot,
                        query_index=index,
                        selected=index in chosen,
                    )
                )
        for number, (human, robot_object) in enumerate(answers.moves, start=1):
            session.add(
                GameMove(
                    participant_id=p.id,
                    robot=robot,
                    round=number,
                    human_object=human,
                    robot_object=robot_object,
                )
            )
        for item, value in answers.ratings.items():
            session.add(Rating(participant_id=p.id, robot=robot, item=item, value=value))
    if status == "completed":
        session.add(Demographics(participant_id=p.id, age=age, gender=gender, feedback="ok"))
    session.commit()
    return p


def prolific_approval(session: Session, p: Participant, status: str, **values: Any) -> PayoutCall:
    """A Prolific approval of the participant's submission as a payout run stores it,
    committed: ``sent``, or ``pending`` (its answer never came back)."""
    call = PayoutCall(
        participant_id=p.id,
        platform="prolific",
        action="approve",
        request={"submission_id": p.assignment_id, "body": {"action": "APPROVE"}},
        unique_token=f"approve-{p.public_id}-1",
        status=status,
        **values,
    )
    session.add(call)
    session.commit()
    return call


def reachable_queries(stimulus_set: StimulusSet, robot: str) -> list[int]:
    points = stimulus_set.bundle["robots"][robot]["query_points"]
    return [p["index"] for p in points if p["reachable"]]


# Moves of the synthetic bundle's game (o1, o2 reachable): +2 and 0.
BEST_GAME = [("o3", "o1"), ("o4", "o2")]
SLOW_GAME = [("o1", "o2"), ("o3", None), ("o4", None)]
RATINGS = {"reachability": 6, "predictability": 5, "reliability": 4, "trust": 3}


def session_for(settings: Settings) -> Session:
    return get_sessionmaker(settings.resolved_database_url)()
