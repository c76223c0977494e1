"""Bad and out-of-order requests: clear 4xx answers in the shapes of docs/protocol.md, section 3,
and nothing stored changes."""

from __future__ import annotations

from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select, update
from sqlalchemy.orm import Session

from app import models
from app.db import build_engine
from app.services.participant.assignment import abandonment_sweep
from tests.support.participant import (
    CORRECT_ANSWERS,
    RATINGS,
    Bot,
    client_for,
    prepared_settings,
    snapshot,
)


@pytest.fixture
def client(database_url: str, tmp_path: Path, stimulus_bundle: Path) -> Iterator[TestClient]:
    settings = prepared_settings(database_url, tmp_path / "var", stimulus_bundle)
    with client_for(settings) as client:
        client.database_url = database_url  # type: ignore[attr-defined]
        yield client


def _refused(
    client: TestClient, method: str, url: str, status: int, headers: Any = None, **kwargs: Any
) -> Any:
    before = snapshot(client.database_url)  # type: ignore[attr-defined]
    response = client.request(method, url, headers=headers or {}, **kwargs)
    assert response.status_code == status, (url, response.status_code, response.text)
    assert snapshot(client.database_url) == before  # type: ignore[attr-defined]
    return response.json()["detail"]


def _at_estimate(client: TestClient, worker: str = "E1") -> tuple[Bot, str]:
    bot = Bot(client, worker)
    bot.start()
    bot.call("POST", "/api/instructions", json={"answers": CORRECT_ANSWERS})
    robot = bot.session["robot_order"][0]
    for demo in bot.call("GET", f"/api/robots/{robot}/demonstrations")["demos"]:
        body = {"demo_index": demo["index"], "duration_ms": demo["duration_s"] * 1000}
        bot.call("POST", f"/api/robots/{robot}/views", expect=204, json=body)
    return bot, robot


def test_authentication_comes_first(client: TestClient) -> None:
    bot = Bot(client, "AU")
    bot.start()
    for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": "Basic abc"}):
        detail = _refused(client, "POST", "/api/robots/Z/estimate", 401, headers, json={})
        assert isinstance(detail, str) and detail
    detail = _refused(client, "GET", "/api/session", 401, cookies={"calib_session": "x"})
    assert "session" in detail.lower()


def test_unknown_robot_is_404_before_the_body_and_the_step(client: TestClient) -> None:
    bot = Bot(client, "NR")
    bot.start()
    for method, path, body in [
        ("GET", "demonstrations", None),
        ("GET", "queries", None),
        ("GET", "game", None),
        ("POST", "views", {"demo_index": "bad"}),
        ("POST", "estimate", {"selected": "bad"}),
        ("POST", "game/moves", {}),
        ("POST", "survey", {"ratings": {}}),
    ]:
        detail = _refused(client, method, f"/api/robots/Z/{path}", 404, bot.headers, json=body)
        assert "Unknown robot 'Z'" in detail


def test_malformed_bodies_are_422_naming_the_field(client: TestClient) -> None:
    bot, robot = _at_estimate(client)
    cases: list[tuple[str, Any, list[Any]]] = [
        (f"/api/robots/{robot}/estimate", {"selected": "1,2"}, ["body", "selected"]),
        (f"/api/robots/{robot}/estimate", {"selected": [1, "2"]}, ["body", "selected", 1]),
        (f"/api/robots/{robot}/estimate", {"selected": [999]}, ["body", "selected", 0]),
        (f"/api/robots/{robot}/estimate", {"selected": [1, 1]}, ["body", "selected"]),
        (f"/api/robots/{robot}/estimate", {"selected": [], "x": 1}, ["body", "x"]),
        (f"/api/robots/{robot}/views", {"demo_index": 9, "duration_ms": 5}, ["body", "demo_index"]),
        (
            f"/api/robots/{robot}/views",
            {"demo_index": 0, "duration_ms": -1},
            ["body", "duration_ms"],
        ),
        (
            f"/api/robots/{robot}/survey",
            {"ratings": {**RATINGS, "trust": 8}},
            ["body", "ratings", "trust"],
        ),
        (
            f"/api/robots/{robot}/survey",
            {"ratings": {"trust": 3}},
            ["body", "ratings", "reachability"],
        ),
        (f"/api/robots/{robot}/game/moves", {"object_id": ""}, ["body", "object_id"]),
        ("/api/instructions", {"answers": {"view": "nonsense"}}, ["body", "answers", "view"]),
        ("/api/instructions", {"answers": {"nope": "x"}}, ["body", "answers", "nope"]),
        ("/api/demographics", {"age": "old"}, ["body", "age"]),
        ("/api/demographics", {"age": 400}, ["body", "age"]),
    ]
    for url, body, loc in cases:
        detail = _refused(client, "POST", url, 422, bot.headers, json=body)
        assert isinstance(detail, list) and {"loc", "msg", "type"} <= set(detail[0])
        assert any(error["loc"] == loc for error in detail), (url, body, detail)
    raw = _refused(
        client,
        "POST",
        f"/api/robots/{robot}/estimate",
        422,
        {**bot.headers, "Content-Type": "application/json"},
        content=b"{not json",
    )
    assert raw[0]["type"] == "json_invalid"


def test_session_creation_refuses_bad_input(client: TestClient) -> None:
    good = {
        "worker_id": "S1",
        "assignment_id": "A1",
        "hit_id": "H1",
        "source": "mturk",
        "mode": "live",
        "consent": True,
    }
    for change, field in [
        ({"hit_id": ""}, "hit_id"),
        ({"assignment_id": " "}, "assignment_id"),
        ({"source": "prolific", "hit_id": ""}, "hit_id"),
        ({"consent": False}, "consent"),
        ({"worker_id": "   "}, "worker_id"),
        ({"assignment_id": "ASSIGNMENT_ID_NOT_AVAILABLE"}, "assignment_id"),
        ({"source": "facebook"}, "source"),
        ({"mode": "prod"}, "mode"),
        ({"turk_submit_to": "https://evil.example"}, "turk_submit_to"),
        ({"condition": "belief"}, None),
    ]:
        detail = _refused(client, "POST", "/api/sessions", 422, json={**good, **change})
        if field:
            assert any(field in error["loc"] for error in detail), detail
    created = client.post("/api/sessions", json={**good, "mode": "debug", "condition": "static"})
    assert created.status_code == 201 and created.json()["condition"] == "static"


def test_out_of_order_answers_are_409_with_the_expected_step(client: TestClient) -> None:
    bot = Bot(client, "OO")
    bot.start()
    robot = bot.session["robot_order"][0]
    later = bot.session["robot_order"][1]
    instructions = {"index": 0, "total": 15, "kind": "instructions", "robot": None}
    for method, url, body in [
        ("GET", f"/api/robots/{robot}/demonstrations", None),
        ("GET", f"/api/robots/{robot}/queries", None),
        ("GET", f"/api/robots/{robot}/game", None),
        ("POST", f"/api/robots/{robot}/views", {"demo_index": 0, "duration_ms": 5000}),
        ("POST", f"/api/robots/{robot}/estimate", {"selected": [1]}),
        ("POST", f"/api/robots/{robot}/game/moves", {"object_id": "o1"}),
        ("POST", f"/api/robots/{robot}/survey", {"ratings": RATINGS}),
        ("POST", "/api/demographics", {"age": 30}),
        ("POST", "/api/complete", None),
    ]:
        detail = _refused(client, method, url, 409, bot.headers, json=body)
        assert detail["expected"] == instructions and detail["message"], (url, detail)
    bot.call("POST", "/api/instructions", json={"answers": CORRECT_ANSWERS})
    # The next robot's stimuli stay locked while the first is in calibration.
    detail = _refused(client, "GET", f"/api/robots/{later}/demonstrations", 409, bot.headers)
    assert detail["expected"]["kind"] == "calibration" and detail["expected"]["robot"] == robot
    # A view too short to count is stored but does not complete the calibration.
    bot.call(
        "POST", f"/api/robots/{robot}/views", expect=204, json={"demo_index": 0, "duration_ms": 10}
    )
    assert bot.call("GET", "/api/session")["step"]["kind"] == "calibration"


def test_changed_answers_are_409_and_change_nothing(client: TestClient) -> None:
    bot, robot = _at_estimate(client, "CH")
    bot.call("POST", f"/api/robots/{robot}/estimate", json={"selected": [0, 1]})
    detail = _refused(
        client, "POST", f"/api/robots/{robot}/estimate", 409, bot.headers, json={"selected": [0]}
    )
    assert isinstance(detail, str) and "cannot be changed" in detail
    detail = _refused(
        client,
        "POST",
        "/api/instructions",
        409,
        bot.headers,
        json={"answers": {**CORRECT_ANSWERS, "view": "From the side"}},
    )
    assert isinstance(detail, str)
    bot.call("POST", f"/api/robots/{robot}/game/moves", json={"object_id": "o4"})
    detail = _refused(
        client,
        "POST",
        f"/api/robots/{robot}/game/moves",
        409,
        bot.headers,
        json={"object_id": "zz"},
    )
    assert "not on the table" in detail
    state = bot.call("GET", f"/api/robots/{robot}/game")
    taken = next(
        o["id"] for o in state["objects"] if o["id"] not in state["remaining"] and o["id"] != "o4"
    )
    detail = _refused(
        client,
        "POST",
        f"/api/robots/{robot}/game/moves",
        409,
        bot.headers,
        json={"object_id": taken},
    )
    assert "not on the table" in detail


def test_recruitment_closed_is_403(client: TestClient) -> None:
    engine = build_engine(client.database_url)  # type: ignore[attr-defined]
    with Session(engine) as session:
        session.execute(update(models.Study).values(recruitment_open=False))
        session.commit()
    engine.dispose()
    body = {
        "worker_id": "C1",
        "assignment_id": "A",
        "hit_id": "H",
        "source": "mturk",
        "mode": "live",
        "consent": True,
    }
    assert _refused(client, "POST", "/api/sessions", 403, json=body) == "recruitment_closed"
    # Pilots still run.
    assert client.post("/api/sessions", json={**body, "mode": "debug"}).status_code == 201


def test_target_reached_closes_recruitment(client: TestClient) -> None:
    """Targets count completed participants who took at least the study config's
    quality.min_minutes (5): three runs that click through in seconds do not close
    recruitment; once they took 10 minutes, the next completion does."""
    engine = build_engine(client.database_url)  # type: ignore[attr-defined]
    with Session(engine) as session:
        session.execute(update(models.Study).values(target_per_condition=1))
        session.commit()
    for i in range(3):
        Bot(client, f"T{i}").run()
    with Session(engine) as session:
        assert session.get(models.Study, 1).recruitment_open is True  # type: ignore[union-attr]
    last = Bot(client, "T3")
    last.start()  # 201: the fast runs left recruitment open
    with Session(engine) as session:
        done = session.scalars(
            select(models.Participant).where(models.Participant.status == "completed")
        ).all()
        assert len(done) == 3
        for p in done:
            assert p.completed_at is not None
            p.consent_at = p.completed_at - timedelta(minutes=10)
        session.commit()
    last.run()
    with Session(engine) as session:
        assert session.get(models.Study, 1).recruitment_open is False  # type: ignore[union-attr]
    engine.dispose()
    assert Bot(client, "T9").start(expect=403) is not None


def test_abandoned_participants_stop_counting_and_come_back(client: TestClient) -> None:
    quiet = Bot(client, "Q1")
    quiet.start()
    engine = build_engine(client.database_url)  # type: ignore[attr-defined]
    with Session(engine) as session:
        session.execute(
            update(models.Participant).values(last_seen_at=datetime.now(UTC) - timedelta(hours=2))
        )
        session.commit()
    # The next arrival marks the silent one abandoned (the sweep runs once a minute).
    abandonment_sweep.reset()
    newcomer = Bot(client, "Q2")
    newcomer.start()
    with Session(engine) as session:
        statuses = {p.worker_id: p.status for p in session.query(models.Participant)}
        assert statuses == {"Q1": "abandoned", "Q2": "active"}
        kinds = [e.kind for e in session.query(models.Event)]
        assert kinds.count("abandoned") == 1
    assert quiet.call("GET", "/api/session")["status"] == "active"
    with Session(engine) as session:
        kinds = [e.kind for e in session.query(models.Event)]
        assert "resumed" in kinds
    engine.dispose()


def test_text_no_database_can_store_is_422(client: TestClient) -> None:
    bot = Bot(client, "NUL")
    bot.run_until_demographics()
    headers = {**bot.headers, "Content-Type": "application/json"}
    for field, raw in (
        ("feedback", rb'{"feedback": "a\u0000b"}'),
        ("gender", rb'{"gender": "\ud800"}'),
    ):
        detail = _refused(client, "POST", "/api/demographics", 422, headers, content=raw)
        assert detail[0]["loc"][:2] == ["body", field], detail
    bot.call("POST", "/api/demographics", json={"feedback": "fine ✓ 🤖"})


def test_page_events_are_stored_with_their_step_and_capped(client: TestClient) -> None:
    from app.services.participant import answers

    bot = Bot(client, "EV")
    bot.start()
    bot.call("POST", "/api/events", expect=204, json={"kind": "page_hidden"})
    bot.call(
        "POST",
        "/api/events",
        expect=204,
        json={"kind": "window_resized", "data": {"width": 1200, "height": 800}},
    )
    for body in (
        {"kind": "anything"},
        {"kind": "page_hidden", "data": {"x": [1, 2]}},
        {"kind": "page_hidden", "data": {str(i): i for i in range(9)}},
    ):
        _refused(client, "POST", "/api/events", 422, bot.headers, json=body)
    engine = build_engine(client.database_url)  # type: ignore[attr-defined]
    with Session(engine) as session:
        events = [
            (e.kind, e.data)
            for e in session.query(models.Event).filter(models.Event.kind.like("%_%ed"))
        ]
        assert ("window_resized", {"step": 0, "width": 1200, "height": 800}) in events
        assert session.query(models.Event).filter_by(kind="page_hidden").count() == 1
    engine.dispose()
    original = answers.MAX_CLIENT_EVENTS
    answers.MAX_CLIENT_EVENTS = 2
    try:
        before = snapshot(client.database_url)  # type: ignore[attr-defined]
        bot.call("POST", "/api/events", expect=204, json={"kind": "page_visible"})
        assert snapshot(client.database_url)["event"] == before["event"]  # type: ignore[attr-defined]
    finally:
        answers.MAX_CLIENT_EVENTS = original


def test_oversize_bodies_are_413_and_change_nothing(client: TestClient) -> None:
    bot, robot = _at_estimate(client, "BIG")
    url = f"/api/robots/{robot}/estimate"
    padded = {"selected": [0, 1], "padding": "x" * 70_000}
    detail = _refused(client, "POST", url, 413, headers=bot.headers, json=padded)
    assert detail == "The request body is over 65536 bytes."

    def chunked() -> Iterator[bytes]:  # no Content-Length: the limit applies while reading
        yield b'{"selected": [0, 1], "padding": "'
        for _ in range(20):
            yield b"x" * 4096
        yield b'"}'

    _refused(client, "POST", url, 413, headers=bot.headers, content=chunked())
    _refused(client, "POST", "/api/sessions", 413, json={"worker_id": "w" * 70_000})
    # The same answer at its real size is taken afterwards.
    answer = bot.call("POST", url, json={"selected": [0, 1]})
    assert answer["step"]["kind"] == "collaboration"
