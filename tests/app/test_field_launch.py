"""The participant API against people who game the study: modes in production, platform
IDs, the view clock, reservations, the rate limit behind trusted proxies, row caps."""

from __future__ import annotations

from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select, update
from sqlalchemy.orm import Session

from app import models
from app.config import Settings
from app.db import build_engine
from app.services.participant import answers
from app.services.participant.debug_links import make_debug_token
from app.services.study.study_config import load_study_config
from tests.support.participant import (
    CORRECT_ANSWERS,
    Bot,
    client_for,
    prepared_settings,
    row_counts,
    snapshot,
)
from tests.support.server import LiveServer

WRONG_ANSWERS = {
    q["id"]: next(c for c in q["choices"] if c != q["answer"])
    for q in load_study_config(None).data["comprehension"]
}


ADMIN = {"Authorization": "Bearer admin-token-0123456789-abcdefghijklmnop"}


def _client(database_url: str, tmp_path: Path, bundle: Path, **overrides: Any) -> TestClient:
    settings = prepared_settings(database_url, tmp_path / "var", bundle, **overrides)
    client = client_for(settings).__enter__()
    client.database_url = database_url  # type: ignore[attr-defined]
    client.settings = settings  # type: ignore[attr-defined]
    return client


@pytest.fixture
def production(database_url: str, tmp_path: Path, stimulus_bundle: Path) -> Iterator[TestClient]:
    client = _client(database_url, tmp_path, stimulus_bundle, env="production")
    yield client
    client.__exit__(None, None, None)


@pytest.fixture
def clocked(database_url: str, tmp_path: Path, stimulus_bundle: Path) -> Iterator[TestClient]:
    """Development settings with the view clock on, as it is by default."""
    client = _client(database_url, tmp_path, stimulus_bundle, view_clock=True)
    yield client
    client.__exit__(None, None, None)


@pytest.fixture
def client(database_url: str, tmp_path: Path, stimulus_bundle: Path) -> Iterator[TestClient]:
    client = _client(database_url, tmp_path, stimulus_bundle)
    yield client
    client.__exit__(None, None, None)


def _engine(client: TestClient) -> Any:
    return build_engine(client.database_url)  # type: ignore[attr-defined]


def _session_body(worker: str, **extra: Any) -> dict[str, Any]:
    return {
        "worker_id": worker,
        "assignment_id": f"A-{worker}",
        "hit_id": "H1",
        "source": "mturk",
        "mode": "live",
        "consent": True,
        **extra,
    }


def _refused(client: TestClient, status: int, body: dict[str, Any]) -> Any:
    before = snapshot(client.database_url)  # type: ignore[attr-defined]
    response = client.post("/api/sessions", json=body)
    assert response.status_code == status, response.text
    assert snapshot(client.database_url) == before  # type: ignore[attr-defined]
    return response.json()["detail"]


# -- modes ------------------------------------------------------------------------------------


def test_production_grants_debug_only_with_a_genuine_unexpired_link(
    production: TestClient,
) -> None:
    settings: Settings = production.settings  # type: ignore[attr-defined]
    assert settings.is_production
    expired = make_debug_token(settings.secret_key, 1, now=datetime.now(UTC).timestamp() - 7200)
    forged = make_debug_token("another-secret-key-of-enough-length-000", 1)
    for link in (None, "1", forged, expired):
        detail = _refused(production, 403, _session_body("D1", mode="debug", debug_link=link))
        assert detail == "mode_not_allowed"
    good = make_debug_token(settings.secret_key, 1)
    bot = Bot(production, "D1", mode="debug", debug_link=good)
    assert bot.start()["participant_id"]
    # A debug run never gets a real completion code, not even on Prolific.
    assert bot.run()["completion_code"].startswith("TEST-")


def test_production_grants_sandbox_only_from_the_mturk_sandbox(production: TestClient) -> None:
    for submit_to in (None, "https://www.mturk.com"):
        body = _session_body("S1", mode="sandbox", turk_submit_to=submit_to)
        assert _refused(production, 403, body) == "mode_not_allowed"
    bot = Bot(production, "S1", mode="sandbox", turk_submit_to="https://workersandbox.mturk.com")
    bot.start()
    assert bot.run()["completion_code"].startswith("TEST-")
    # Live needs nothing more.
    assert Bot(production, "L1").run()["completion_code"].startswith("CAL-")


def test_sandbox_prolific_runs_never_receive_the_study_code(client: TestClient) -> None:
    bot = Bot(client, "5f0c1e2d3b4a", mode="sandbox", source="prolific")
    done = bot.run()
    assert done["completion_code"].startswith("TEST-")
    assert done["completion_url"] is None
    live = Bot(client, "5f0c1e2d3b4b", source="prolific").run()
    assert live["completion_url"] and live["completion_code"] in live["completion_url"]


def test_the_study_page_asks_for_debug_only_with_its_link(production: TestClient) -> None:
    settings: Settings = production.settings  # type: ignore[attr-defined]
    assert 'data-mode="live"' in production.get("/study?debug=1").text
    link = make_debug_token(settings.secret_key, 2)
    page = production.get(f"/study?debug={link}").text
    assert 'data-mode="debug"' in page and f'data-debug-link="{link}"' in page
    sandbox = production.get(
        "/study?workerId=W1&assignmentId=A1&hitId=H1"
        "&turkSubmitTo=https%3A%2F%2Fworkersandbox.mturk.com"
    ).text
    assert 'data-mode="sandbox"' in sandbox
    lookalike = production.get(
        "/study?workerId=W1&assignmentId=A1&turkSubmitTo=https%3A%2F%2Fsandbox.example.com"
    ).text
    assert 'data-mode="live"' in lookalike


# -- IDs ----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("worker_id", '=HYPERLINK("http://x")'),
        ("worker_id", "A" * 65),
        ("worker_id", ""),
        ("worker_id", "A1 B2"),
        ("assignment_id", "@SUM(1)"),
        ("hit_id", "H\u00e91"),
    ],
)
def test_platform_ids_outside_their_alphabet_are_422_naming_the_field(
    client: TestClient, field: str, value: str
) -> None:
    detail = _refused(client, 422, {**_session_body("W1"), field: value})
    assert detail[0]["loc"] == ["body", field], detail


def test_worker_ids_differing_in_case_are_one_worker(client: TestClient) -> None:
    first = Bot(client, "W-alice")
    first.start()
    again = client.post("/api/sessions", json=_session_body("w-ALICE", assignment_id="A-W-alice"))
    assert again.status_code == 200
    assert again.json()["participant_id"] == first.session["participant_id"]
    other = _refused(client, 409, _session_body("w-alice", assignment_id="A-other"))
    assert "already taken part" in other


# -- the view clock ---------------------------------------------------------------------------


def _at_calibration(client: TestClient, worker: str, **extra: Any) -> tuple[Bot, str, list[Any]]:
    bot = Bot(client, worker, **extra)
    bot.start()
    bot.call("POST", "/api/instructions", json={"answers": CORRECT_ANSWERS})
    robot = bot.session["robot_order"][0]
    demos = bot.call("GET", f"/api/robots/{robot}/demonstrations")["demos"]
    return bot, robot, demos


def _step_began(client: TestClient, seconds_ago: float) -> None:
    with Session(_engine(client)) as session:
        session.execute(
            update(models.Participant).values(
                step_started_at=datetime.now(UTC) - timedelta(seconds=seconds_ago)
            )
        )
        session.commit()


def _least_s(demo: dict[str, Any]) -> float:
    return float(demo["duration_s"]) - 1.0 / float(demo["fps"])


def test_views_faster_than_the_servers_clock_are_too_soon(clocked: TestClient) -> None:
    bot, robot, demos = _at_calibration(clocked, "VC1")
    full = [{"demo_index": d["index"], "duration_ms": 1000 * d["duration_s"]} for d in demos]
    url = f"/api/robots/{robot}/views"
    before = snapshot(clocked.database_url)  # type: ignore[attr-defined]
    early = clocked.post(url, json=full[0], headers=bot.headers)
    assert early.status_code == 409, early.text
    detail = early.json()["detail"]
    assert detail["message"] == "too_soon" and detail["expected"]["kind"] == "calibration"
    assert 0 < detail["retry_after_ms"] <= 1000 * _least_s(demos[0]) + 1
    assert snapshot(clocked.database_url) == before  # type: ignore[attr-defined]
    # Once the first demo's time has passed it counts, but the second needs its own time
    # on top: the clock sums the demos counted in the step.
    _step_began(clocked, _least_s(demos[0]) + 0.2)
    bot.call("POST", url, expect=204, json=full[0])
    second = clocked.post(url, json=full[1], headers=bot.headers)
    assert second.status_code == 409
    wait_ms = second.json()["detail"]["retry_after_ms"]
    assert abs(wait_ms - 1000 * (_least_s(demos[1]) - 0.2)) < 500, wait_ms
    # A report that would not count (an interrupted play) is stored without waiting.
    bot.call("POST", url, expect=204, json={"demo_index": 1, "duration_ms": 10})
    _step_began(clocked, sum(_least_s(d) for d in demos) + 1)
    for body in full[1:]:
        bot.call("POST", url, expect=204, json=body)
    assert bot.call("GET", "/api/session")["step"]["kind"] == "estimate"
    # Replays after the step are never held.
    bot.call("POST", url, expect=204, json=full[0])


def test_the_view_clock_spares_debug_runs_and_can_be_turned_off(
    clocked: TestClient, client: TestClient
) -> None:
    for target, mode in ((clocked, "debug"), (client, "live")):
        bot, robot, demos = _at_calibration(target, f"VC-{mode}", mode=mode)
        for demo in demos:
            body = {"demo_index": demo["index"], "duration_ms": 1000 * demo["duration_s"]}
            bot.call("POST", f"/api/robots/{robot}/views", expect=204, json=body)
        assert bot.call("GET", "/api/session")["step"]["kind"] == "estimate"


# -- reservations -----------------------------------------------------------------------------


def _set(client: TestClient, **values: Any) -> None:
    with Session(_engine(client)) as session:
        session.execute(update(models.Study).values(**values))
        session.commit()


def test_arrivals_that_never_answer_hold_their_slot_only_briefly(client: TestClient) -> None:
    """Reservations balance the conditions; they never close recruitment."""
    _set(client, target_per_condition=1)
    silent = [Bot(client, f"R{i}") for i in range(3)]
    assert len({bot.start()["condition"] for bot in silent}) == 3  # one in each condition
    # One of them answers; the reservations of the other two run out.
    silent[0].call("POST", "/api/instructions", json={"answers": WRONG_ANSWERS})
    with Session(_engine(client)) as session:
        session.execute(
            update(models.Participant).values(
                created_at=datetime.now(UTC) - timedelta(minutes=6),
                consent_at=datetime.now(UTC) - timedelta(minutes=6),
            )
        )
        session.commit()
        answered = session.scalars(
            select(models.Participant).where(models.Participant.first_answer_at.is_not(None))
        ).all()
        assert [p.worker_id for p in answered] == ["R0"]
    late = [Bot(client, f"N{i}") for i in range(2)]
    conditions = {bot.start()["condition"] for bot in late}
    assert silent[0].session["condition"] not in conditions
    assert len(conditions) == 2


def _complete(client: TestClient, minutes: float) -> None:
    """Every participant completed, ``minutes`` after their consent."""
    now = datetime.now(UTC)
    with Session(_engine(client)) as session:
        session.execute(
            update(models.Participant).values(
                status="completed",
                consent_at=now - timedelta(minutes=minutes),
                completed_at=now,
            )
        )
        session.commit()


def test_scripted_arrivals_that_answer_nothing_never_close_recruitment(
    client: TestClient,
) -> None:
    """50 arrivals that answer nothing, at a target of 1 per condition: the next real
    arrival still gets in. Targets count completed participants, and nothing else."""
    _set(client, target_per_condition=1)
    for i in range(50):
        Bot(client, f"SCRIPT{i}").start()
    real = Bot(client, "REAL1")
    assert real.start()["condition"]  # 201
    real.call("POST", "/api/instructions", json={"answers": WRONG_ANSWERS})  # one answer
    assert Bot(client, "REAL2").start()["condition"]
    recruitment = client.get("/api/admin/recruitment", headers=ADMIN).json()
    assert recruitment["open"] and not recruitment["targets_reached"]
    assert set(recruitment["completed_per_condition"].values()) == {0}
    # Completed in a minute (under quality.min_minutes, 5): still no target counts them.
    _complete(client, minutes=1)
    assert Bot(client, "REAL3").start()["condition"]
    recruitment = client.get("/api/admin/recruitment", headers=ADMIN).json()
    assert recruitment["open"] and set(recruitment["completed_per_condition"].values()) == {0}
    # Once they complete in 10 minutes, every condition has its target: the next arrival
    # is refused.
    _complete(client, minutes=10)
    assert Bot(client, "REAL4").start(expect=403)["detail"] == "recruitment_closed"
    recruitment = client.get("/api/admin/recruitment", headers=ADMIN).json()
    assert recruitment["targets_reached"]
    assert min(recruitment["completed_per_condition"].values()) >= 1


# -- the rate limit ---------------------------------------------------------------------------


def test_session_creation_is_limited_in_production_by_default(production: TestClient) -> None:
    for i in range(20):
        assert production.post("/api/sessions", json=_session_body(f"RL{i}")).status_code == 201
    before = row_counts(production.database_url)  # type: ignore[attr-defined]
    limited = production.post("/api/sessions", json=_session_body("RL20"))
    assert limited.status_code == 429
    assert 0 < int(limited.headers["retry-after"]) <= 60
    assert "Too many new sessions" in limited.json()["detail"]
    assert row_counts(production.database_url) == before  # type: ignore[attr-defined]


def test_development_has_no_limit_unless_set(client: TestClient) -> None:
    for i in range(25):
        assert client.post("/api/sessions", json=_session_body(f"DL{i}")).status_code == 201


@pytest.mark.parametrize("trusted", [True, False], ids=["trusted-proxy", "untrusted"])
def test_forwarded_addresses_count_only_from_trusted_proxies(
    tmp_path: Path, stimulus_bundle: Path, trusted: bool
) -> None:
    env = {"CALIB_STIMULI": str(stimulus_bundle), "CALIB_SESSION_RATE_LIMIT": "2"}
    if trusted:
        env["CALIB_TRUSTED_PROXIES"] = "127.0.0.1, ::1"
    server = LiveServer(var_dir=tmp_path / "var", env=env)
    server.start()
    try:
        with httpx.Client(base_url=server.base_url, timeout=30) as http:

            def arrive(worker: str, address: str) -> int:
                headers = {"X-Forwarded-For": address}
                return http.post(
                    "/api/sessions", json=_session_body(worker), headers=headers
                ).status_code

            first = [arrive(f"P{i}", "203.0.113.5") for i in range(3)]
            other = arrive("P9", "203.0.113.77")
    finally:
        server.stop()
    assert first == [201, 201, 429]
    # Behind a trusted proxy each participant has their own budget; from anyone else the
    # header is ignored, so a script cannot buy a new budget by inventing addresses.
    assert other == (201 if trusted else 429)


# -- caps and tags ------------------------------------------------------------------------------


def test_failed_quiz_attempts_are_capped(client: TestClient) -> None:
    bot = Bot(client, "QZ")
    bot.start()
    for _ in range(answers.MAX_INSTRUCTION_ATTEMPTS):
        bot.call("POST", "/api/instructions", json={"answers": WRONG_ANSWERS})
    before = snapshot(client.database_url)  # type: ignore[attr-defined]
    refused = client.post("/api/instructions", json={"answers": WRONG_ANSWERS}, headers=bot.headers)
    assert refused.status_code == 429 and "comprehension check" in refused.json()["detail"]
    assert snapshot(client.database_url) == before  # type: ignore[attr-defined]


def test_view_reports_are_capped_per_robot(client: TestClient) -> None:
    bot, robot, _demos = _at_calibration(client, "VW")
    url = f"/api/robots/{robot}/views"
    for _ in range(answers.MAX_VIEWS_PER_ROBOT):
        bot.call("POST", url, expect=204, json={"demo_index": 0, "duration_ms": 5})
    refused = client.post(url, json={"demo_index": 0, "duration_ms": 5}, headers=bot.headers)
    assert refused.status_code == 429
    with Session(_engine(client)) as session:
        count = session.scalar(select(func.count()).select_from(models.DemoView))
    assert count == answers.MAX_VIEWS_PER_ROBOT


def test_a_page_cannot_rewrite_the_step_of_its_events(client: TestClient) -> None:
    bot = Bot(client, "TAG")
    bot.start()
    body = {"kind": "page_hidden", "data": {"step": 12, "note": "x"}}
    bot.call("POST", "/api/events", expect=204, json=body)
    with Session(_engine(client)) as session:
        event = session.scalars(
            select(models.Event).where(models.Event.kind == "page_hidden")
        ).one()
    assert event.data == {"step": 0, "note": "x"}
