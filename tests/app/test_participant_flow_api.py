"""A bot takes whole studies through the participant API, on SQLite and PostgreSQL,
and the stored rows are checked: every answer is a row of its own."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.orm import Session

from app import models
from app.db import build_engine
from tests.support.participant import RATINGS, ROW_TABLES, Bot, client_for, prepared_settings

FORBIDDEN_KEYS = {"reachable", "grid", "simulated_iou_after", "q", "target", "start_q"}


@pytest.fixture
def client(database_url: str, tmp_path: Path, stimulus_bundle: Path) -> Iterator[TestClient]:
    settings = prepared_settings(database_url, tmp_path / "var", stimulus_bundle)
    with client_for(settings) as client:
        client.database_url = database_url  # type: ignore[attr-defined]
        yield client


def walk_keys(value: Any) -> Iterator[str]:
    if isinstance(value, dict):
        for key, item in value.items():
            yield key
            yield from walk_keys(item)
    elif isinstance(value, list):
        for item in value:
            yield from walk_keys(item)


def test_a_bot_per_condition_completes_and_every_answer_is_stored(client: TestClient) -> None:
    bots = [Bot(client, f"W{i}") for i in range(3)]
    finished = [bot.run() for bot in bots]
    conditions = sorted(bot.session["condition"] for bot in bots)
    assert conditions == ["belief", "static", "traversal"]
    for bot, done in zip(bots, finished, strict=True):
        assert done["completion_code"].startswith("CAL-")
        assert sorted(bot.session["robot_order"]) == ["A", "B", "C"]
        session = bot.call("GET", "/api/session")
        assert session["status"] == "completed"
        assert session["completion_code"] == done["completion_code"]
        assert session["step"] == {"index": 14, "total": 15, "kind": "done", "robot": None}

    engine = build_engine(client.database_url)  # type: ignore[attr-defined]
    with Session(engine) as session:
        for bot in bots:
            p = session.scalars(
                select(models.Participant).where(
                    models.Participant.public_id == bot.session["participant_id"]
                )
            ).one()
            assert p.status == "completed" and p.completed_at is not None
            assert p.stimulus_set_id is not None and len(p.study_config_hash) == 64
            assert p.user_agent  # stored with the consent
            rows = {
                table.__tablename__: session.scalars(
                    select(table).where(table.participant_id == p.id)
                ).all()
                for table in ROW_TABLES
                if table is not models.Participant
            }
            assert len(rows["instruction_attempt"]) == 1
            assert len(rows["demo_view"]) == 12 and all(v.complete for v in rows["demo_view"])
            assert len(rows["estimate"]) == 36 + 36 + 25
            selected = {(e.robot, e.query_index) for e in rows["estimate"] if e.selected}
            assert ("A", 0) in selected and ("A", 1) not in selected
            # Unreachable objects first: the table is cleared in two rounds per robot.
            assert len(rows["game_move"]) == 6
            assert all(m.robot_object in ("o1", "o2") for m in rows["game_move"])
            assert {(r.item, r.value) for r in rows["rating"]} == set(RATINGS.items())
            assert len(rows["rating"]) == 12
            assert rows["demographics"][0].age == 33
            kinds = [e.kind for e in rows["event"]]
            assert kinds.count("step") == 14 and "consent" in kinds and "completed" in kinds
    engine.dispose()


def test_no_ground_truth_in_any_participant_response(client: TestClient) -> None:
    bot = Bot(client, "GT")
    bot.run()
    for robot in ("A", "B", "C"):
        bot.call("GET", f"/api/robots/{robot}/demonstrations")
        bot.call("GET", f"/api/robots/{robot}/queries")
        bot.call("GET", f"/api/robots/{robot}/game")
    assert len(bot.responses) > 30  # the whole walk, then every robot's stimuli again
    for response in bot.responses:
        leaked = FORBIDDEN_KEYS & set(walk_keys(response))
        assert not leaked, (leaked, str(response)[:200])


def test_resume_gives_the_same_participant_and_token(client: TestClient) -> None:
    bot = Bot(client, "R1")
    first = bot.start()
    bot.call(
        "POST",
        "/api/instructions",
        json={
            "answers": {
                "view": "From the side",
                "estimate": "The points I like best",
                "game": "By letting the robot pick first",
            }
        },
    )
    again = bot.start(expect=200)
    assert again == {**first, "step": again["step"]}
    assert again["token"] == first["token"] and again["step"]["index"] == 0
    # The cookie alone (no header) finds the session too.
    fresh = client.get("/api/session", cookies={"calib_session": first["token"]})
    assert fresh.status_code == 200 and fresh.json()["participant_id"] == first["participant_id"]
    # The header wins over the cookie.
    wrong_cookie = client.get(
        "/api/session", headers=bot.headers, cookies={"calib_session": "nonsense"}
    )
    assert wrong_cookie.status_code == 200
    # Another assignment for the same worker is refused with a clear message.
    other = client.post(
        "/api/sessions",
        json={
            "worker_id": "R1",
            "assignment_id": "another",
            "hit_id": "H1",
            "source": "mturk",
            "mode": "live",
            "consent": True,
        },
    )
    assert other.status_code == 409
    assert "already taken part" in other.json()["detail"]
    # The same worker in sandbox mode is a run of its own.
    sandbox = Bot(client, "R1", mode="sandbox")
    assert sandbox.start()["participant_id"] != first["participant_id"]


def test_prolific_participants_get_the_study_code_and_url(client: TestClient) -> None:
    bot = Bot(client, "P1", source="prolific")
    bot.extra["source"] = "prolific"
    done = bot.run()
    assert done["completion_code"] == "C1CALIB0"
    assert done["completion_url"] == "https://app.prolific.com/submissions/complete?cc=C1CALIB0"


def test_replays_return_the_same_answer(client: TestClient) -> None:
    bot = Bot(client, "RP")
    bot.start()
    from tests.support.participant import CORRECT_ANSWERS

    first = bot.call("POST", "/api/instructions", json={"answers": CORRECT_ANSWERS})
    assert bot.call("POST", "/api/instructions", json={"answers": CORRECT_ANSWERS}) == first
    robot = bot.session["robot_order"][0]
    demos = bot.call("GET", f"/api/robots/{robot}/demonstrations")["demos"]
    for demo in demos:
        body = {"demo_index": demo["index"], "duration_ms": demo["duration_s"] * 1000}
        bot.call("POST", f"/api/robots/{robot}/views", expect=204, json=body)
    estimate = bot.call("POST", f"/api/robots/{robot}/estimate", json={"selected": [2, 1]})
    assert bot.call("POST", f"/api/robots/{robot}/estimate", json={"selected": [1, 2]}) == estimate
    move = bot.call("POST", f"/api/robots/{robot}/game/moves", json={"object_id": "o3"})
    assert move["round"] == 1 and move["human"] == "o3" and move["robot"] in ("o1", "o2")
    assert bot.call("POST", f"/api/robots/{robot}/game/moves", json={"object_id": "o3"}) == move
    last = bot.call("POST", f"/api/robots/{robot}/game/moves", json={"object_id": "o4"})
    assert last["done"] and last["reward"] == 2.0 and last["step"]["kind"] == "survey"
    assert bot.call("POST", f"/api/robots/{robot}/game/moves", json={"object_id": "o4"}) == last
    survey = bot.call("POST", f"/api/robots/{robot}/survey", json={"ratings": RATINGS})
    assert bot.call("POST", f"/api/robots/{robot}/survey", json={"ratings": RATINGS}) == survey


def test_a_new_secret_key_renews_the_token_on_resume(
    database_url: str, tmp_path: Path, stimulus_bundle: Path
) -> None:
    settings = prepared_settings(database_url, tmp_path / "var", stimulus_bundle)
    with client_for(settings) as client:
        first = Bot(client, "K1").start()
    rotated = settings.model_copy(update={"secret_key": "another-secret-key-0123456789-abcdefgh"})
    with client_for(rotated) as client:
        bot = Bot(client, "K1")
        again = bot.start(expect=200)
        assert again["participant_id"] == first["participant_id"]
        assert again["token"] != first["token"]
        assert bot.call("GET", "/api/session")["step"]["kind"] == "instructions"
        stale = client.get("/api/session", headers={"Authorization": f"Bearer {first['token']}"})
        assert stale.status_code == 401
