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
from app.services.stimuli import prepare
from app.services.study_config import load_study_config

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
    """Settings of an app on a migrated database holding the bundle. The bots here report
    each demo as soon as it is shown, so the view clock is off unless a test turns it on
    (``view_clock=True``) to test the clock itself."""
    upgrade(database_url)
    config = load_study_config(None)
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


class Bot:
    """Takes one participant through the whole study over HTTP, as the page would."""

    def __init__(self, client: Any, worker_id: str, mode: str = "live", **extra: Any) -> None:
        self.client = client
        self.worker_id = worker_id
        self.mode = mode
        self.extra = extra
        self.headers: dict[str, str] = {}
        self.responses: list[Any] = []
        self.session: dict[str, Any] = {}

    def call(self, method: str, url: str, expect: int = 200, **kwargs: Any) -> Any:
        response = self.client.request(method, url, headers=self.headers, **kwargs)
        assert response.status_code == expect, (method, url, response.status_code, response.text)
        if response.content:
            self.responses.append(response.json())
            return response.json()
        return None

    def start(self, expect: int = 201) -> dict[str, Any]:
        body = {
            "worker_id": self.worker_id,
            "assignment_id": f"A-{self.worker_id}",
            "hit_id": "H1",
            "source": "mturk",
            "mode": self.mode,
            "consent": True,
            **self.extra,
        }
        answer = self.call("POST", "/api/sessions", expect=expect, json=body)
        if expect >= 400:
            return dict(answer)
        self.session = answer
        self.headers = {"Authorization": f"Bearer {self.session['token']}"}
        # As in MTurk's frame: the page relies on the header, not on the cookie.
        self.client.cookies.clear()
        return self.session

    def run(self, picks: str = "unreachable-first") -> dict[str, Any]:
        """The whole study; returns the completion answer."""
        step = self.run_until_demographics(picks)
        assert step["kind"] == "demographics", step
        step = self.call(
            "POST",
            "/api/demographics",
            json={"age": 33, "gender": "female", "feedback": "fine"},
        )["step"]
        assert step["kind"] == "done" and step["index"] == 14
        return dict(self.call("POST", "/api/complete"))

    def run_until_demographics(self, picks: str = "unreachable-first") -> dict[str, Any]:
        """Every step up to the demographics; returns the step then."""
        if not self.session:
            self.start()
        self.call("GET", "/api/instructions")
        step = self.call("POST", "/api/instructions", json={"answers": CORRECT_ANSWERS})["step"]
        for robot in self.session["robot_order"]:
            assert step == {**step, "kind": "calibration", "robot": robot}
            demos = self.call("GET", f"/api/robots/{robot}/demonstrations")["demos"]
            for demo in demos:
                self.call(
                    "POST",
                    f"/api/robots/{robot}/views",
                    expect=204,
                    json={"demo_index": demo["index"], "duration_ms": demo["duration_s"] * 1000},
                )
            step = self.call("GET", "/api/session")["step"]
            assert step["kind"] == "estimate", step
            points = self.call("GET", f"/api/robots/{robot}/queries")["points"]
            chosen = [p["index"] for p in points if p["index"] % 3 == 0]
            step = self.call("POST", f"/api/robots/{robot}/estimate", json={"selected": chosen})[
                "step"
            ]
            assert step["kind"] == "collaboration", step
            game = self.call("GET", f"/api/robots/{robot}/game")
            while not game["done"]:
                obj = (
                    game["remaining"][-1] if picks == "unreachable-first" else game["remaining"][0]
                )
                answer = self.call(
                    "POST", f"/api/robots/{robot}/game/moves", json={"object_id": obj}
                )
                game = self.call("GET", f"/api/robots/{robot}/game")
                assert game["remaining"] == answer["remaining"]
            step = self.call("POST", f"/api/robots/{robot}/survey", json={"ratings": RATINGS})[
                "step"
            ]
        return dict(step)
