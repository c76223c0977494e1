"""The live monitor: the active participants of a running set of bots, some mid-study,
with their step, time on it and whether they stalled."""

from __future__ import annotations

from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import update
from sqlalchemy.orm import Session

from app import models
from app.db import build_engine
from app.participant_client import drive, take_study
from tests.app.test_quality import AUTH, Policy, walk
from tests.support.participant import Bot, client_for, prepared_settings


@pytest.fixture
def client(database_url: str, tmp_path: Path, stimulus_bundle: Path) -> Iterator[TestClient]:
    settings = prepared_settings(database_url, tmp_path / "var", stimulus_bundle)
    with client_for(settings) as test_client:
        yield test_client


def test_the_monitor_lists_active_participants_with_their_step(client: TestClient) -> None:
    arriving = walk(client, "M-arrived", until="instructions")
    midway = walk(client, "M-midway", until="collaboration")
    quiet = walk(client, "M-quiet", until="survey")
    gone = walk(client, "M-gone", until="estimate")
    finished = walk(client, "M-finished")
    now = datetime.now(UTC)
    engine = build_engine(client.app.state.settings.resolved_database_url)  # type: ignore[attr-defined]
    with Session(engine) as session:
        for public_id, values in (
            (midway.session["participant_id"], {"step_started_at": now - timedelta(seconds=90)}),
            (quiet.session["participant_id"], {"last_seen_at": now - timedelta(minutes=12)}),
            (gone.session["participant_id"], {"last_seen_at": now - timedelta(minutes=45)}),
        ):
            session.execute(
                update(models.Participant)
                .where(models.Participant.public_id == public_id)
                .values(**values)
            )
        session.commit()
    engine.dispose()
    answer = client.get("/api/admin/monitor", headers=AUTH)
    assert answer.status_code == 200
    body = answer.json()
    assert datetime.fromisoformat(body["now"]) - now < timedelta(seconds=30)
    rows = {r["participant_id"]: r for r in body["participants"]}
    assert set(rows) == {
        arriving.session["participant_id"],
        midway.session["participant_id"],
        quiet.session["participant_id"],
    }
    assert finished.session["participant_id"] not in rows
    first = rows[arriving.session["participant_id"]]
    assert set(first) == {
        "participant_id",
        "condition",
        "mode",
        "step",
        "seconds_on_step",
        "last_seen",
        "stalled",
    }
    assert first["step"] == {"index": 0, "total": 15, "kind": "instructions", "robot": None}
    assert first["mode"] == "live" and first["condition"] == arriving.session["condition"]
    assert first["stalled"] is False
    middle = rows[midway.session["participant_id"]]
    assert middle["step"]["kind"] == "collaboration"
    assert middle["step"]["robot"] == midway.session["robot_order"][0]
    assert 89 <= middle["seconds_on_step"] < 120
    assert rows[quiet.session["participant_id"]]["stalled"] is True
    assert rows[quiet.session["participant_id"]]["step"]["kind"] == "survey"
    assert client.get("/api/admin/monitor").status_code == 401


def test_the_monitor_follows_a_participant_step_by_step(client: TestClient) -> None:
    """Checked after every answer of a running bot: the monitor's step is the server's."""
    waiting = walk(client, "M-waiting", until="estimate")  # another one, paused mid-study
    seen: list[int] = []

    def check(_call: Any, response: Any) -> None:
        body = response.json() if response.content else None
        if not isinstance(body, dict) or "step" not in body:
            return
        rows = {
            r["participant_id"]: r
            for r in client.get("/api/admin/monitor", headers=AUTH).json()["participants"]
        }
        pid = body.get("participant_id") or own["id"]
        own["id"] = pid
        if body["step"]["kind"] == "done":
            assert pid not in rows  # completed: no longer taking the study
        else:
            assert rows[pid]["step"] == body["step"]
            assert rows[pid]["seconds_on_step"] < 60 and rows[pid]["stalled"] is False
        assert rows[waiting.session["participant_id"]]["step"]["kind"] == "estimate"
        seen.append(body["step"]["index"])

    own: dict[str, Any] = {"id": None}
    bot = Bot(client, "M-running")
    drive(take_study(bot.identity(), Policy()), client, on_answer=check)
    assert sorted(set(seen)) == list(range(15))
