"""Helpers for the participant API's tests: an app on a prepared database, and a bot."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from fastapi.testclient import TestClient
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app import models
from app.config import Settings
from app.db import build_engine
from app.main import create_app
from app.migrate import upgrade
from app.participant_client import Identity, RobotContext, Walk, drive, take_study
from app.services.study.stimuli import prepare
from app.services.study.study_config import load_study_config

SECRET = "test-secret-key-0123456789-abcdefghijklmnop"
ROW_TABLES = (
    models.Participant,
    models.InstructionAttempt,
    models.DemoView,
    models.Estimate,
    models.GameMove,
    models.Rating,
    models.Demographics,
    models.Event,
)


def prepared_settings(database_url: str, var_dir: Path, bundle: Path, **overrides: Any) -> Settings:
    """Settings of an app on a migrated database holding the bundle and the study config
    (``study_config``, the default one unless given), as ``serve`` prepares it. The bots
    here report each demo as soon as it is shown, so the view clock is off unless a test
    turns it on (``view_clock=True``) to test the clock itself."""
    upgrade(database_url)
    config = load_study_config(overrides.get("study_config"))
    prepare(database_url, bundle, config.data, config.hash)
    return Settings(
        database_url=database_url,
        var_dir=var_dir,
        stimuli=bundle,
        secret_key=SECRET,
        admin_token="admin-token-0123456789-abcdefghijklmnop",
        admin_password="admin-password-xyz",
        **{"view_clock": False, **overrides},
    )


@contextmanager
def client_for(settings: Settings) -> Iterator[TestClient]:
    with TestClient(create_app(settings)) as client:
        yield client


def row_counts(database_url: str) -> dict[str, int]:
    engine = build_engine(database_url)
    try:
        with Session(engine) as session:
            return {
                table.__tablename__: int(
                    session.scalar(select(func.count()).select_from(table)) or 0
                )
                for table in ROW_TABLES
            }
    finally:
        engine.dispose()


def snapshot(database_url: str) -> dict[str, Any]:
    """Every participant's state and every answer row (for "nothing stored changed")."""
    engine = build_engine(database_url)
    out: dict[str, Any] = {}
    try:
        with Session(engine) as session:
            for table in ROW_TABLES:
                rows = session.scalars(select(table).order_by(table.id)).all()
                out[table.__tablename__] = [
                    {
                        c.name: getattr(row, c.key)
                        for c in table.__table__.columns
                        if c.name != "last_seen_at"
                    }
                    for row in rows
                ]
    finally:
        engine.dispose()
    return out


CORRECT_ANSWERS = {q["id"]: q["answer"] for q in load_study_config(None).data["comprehension"]}
RATINGS = {"reachability": 5, "predictability": 4, "reliability": 6, "trust": 3}


class BotPolicy:
    """The tests' participant: right answers, whole views, every third point, fixed picks."""

    def __init__(self, picks: str = "unreachable-first") -> None:
        self.picks = picks

    def answers(self, questions: Any, wrong: Any) -> dict[str, str]:
        return dict(CORRECT_ANSWERS)

    def view_ms(self, demo: Any) -> float:
        return float(demo["duration_s"]) * 1000

    def estimate(self, robot: RobotContext) -> list[int]:
        return [p["index"] for p in robot.points if p["index"] % 3 == 0]

    def pick(self, robot: RobotContext, remaining: Any) -> str:
        return str(remaining[-1] if self.picks == "unreachable-first" else remaining[0])

    def ratings(self, robot: RobotContext) -> dict[str, int]:
        return dict(RATINGS)

    def demographics(self) -> dict[str, Any]:
        return {"age": 33, "gender": "female", "feedback": "fine"}


class Bot:
    """Takes one participant through the study over HTTP, as the page would: the walk is
    the shared participant-API client's (:mod:`app.participant_client`); :meth:`call`
    sends one request of a test's own."""

    def __init__(self, client: Any, worker_id: str, mode: str = "live", **extra: Any) -> None:
        self.client = client
        self.worker_id = worker_id
        self.mode = mode
        self.extra = extra
        self.headers: dict[str, str] = {}
        self.session: dict[str, Any] = {}
        # Every JSON answer the bot received, for tests that inspect them all.
        self.responses: list[Any] = []

    def _record(self, _call: Any, response: Any) -> None:
        if response.content:
            self.responses.append(response.json())

    def call(self, method: str, url: str, expect: int = 200, **kwargs: Any) -> Any:
        response = self.client.request(method, url, headers=self.headers, **kwargs)
        assert response.status_code == expect, (method, url, response.status_code, response.text)
        self._record(None, response)
        return response.json() if response.content else None

    def identity(self) -> Identity:
        extra = dict(self.extra)
        return Identity(
            worker_id=self.worker_id,
            assignment_id=f"A-{self.worker_id}",
            hit_id="H1",
            source=extra.pop("source", "mturk"),
            mode=self.mode,
            extra=extra,
        )

    def start(self, expect: int = 201) -> dict[str, Any]:
        answer = self.call("POST", "/api/sessions", expect=expect, json=self.identity().body())
        if expect >= 400:
            return dict(answer)
        self._adopt(answer)
        return self.session

    def _adopt(self, session: dict[str, Any]) -> None:
        self.session = session
        self.headers = {"Authorization": f"Bearer {session['token']}"}
        # As in MTurk's frame: the page relies on the header, not on the cookie.
        self.client.cookies.clear()

    def walk(self, picks: str = "unreachable-first", until: str = "done") -> Walk:
        script = take_study(self.identity(), BotPolicy(picks), until)
        walk = drive(script, self.client, on_answer=self._record)
        self._adopt(walk.session)
        return walk

    def run(self, picks: str = "unreachable-first") -> dict[str, Any]:
        """The whole study; returns the completion answer."""
        walk = self.walk(picks)
        assert walk.session["step"]["kind"] == "done" and walk.completion is not None
        return walk.completion

    def run_until_demographics(self, picks: str = "unreachable-first") -> dict[str, Any]:
        """Every step up to the demographics; returns the step then."""
        step = self.walk(picks, until="demographics").session["step"]
        assert step["kind"] == "demographics", step
        return dict(step)


def backdate_consents(database_url: str, minutes: float = 10.0) -> None:
    """Every participant's consent moved ``minutes`` earlier, as if each had been at the
    study that long: recruitment targets count only completions that took at least the
    study config's ``quality.min_minutes``, and a bot takes seconds."""
    from datetime import timedelta

    engine = build_engine(database_url)
    try:
        with Session(engine) as session:
            for p in session.scalars(select(models.Participant)):
                if p.consent_at is not None:
                    p.consent_at = p.consent_at - timedelta(minutes=minutes)
            session.commit()
    finally:
        engine.dispose()


def participants_by_worker(database_url: str) -> dict[str, models.Participant]:
    """Every participant row, by worker ID (detached: read their columns)."""
    engine = build_engine(database_url)
    try:
        with Session(engine) as session:
            return {p.worker_id: p for p in session.scalars(select(models.Participant))}
    finally:
        engine.dispose()


def events_of(database_url: str, kind: str) -> list[models.Event]:
    """Every event of that kind, oldest first."""
    engine = build_engine(database_url)
    try:
        with Session(engine) as session:
            query = select(models.Event).where(models.Event.kind == kind).order_by(models.Event.id)
            return list(session.scalars(query))
    finally:
        engine.dispose()
