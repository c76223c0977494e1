"""The overview's live parts in headless Chromium: the monitor follows a participant who
advances while the page is open, marks a stalled one, and the pilot's status follows its
run, all without a reload."""

from __future__ import annotations

import time
import uuid
from datetime import UTC, datetime, timedelta

import httpx
import pytest
from sqlalchemy import update
from sqlalchemy.orm import Session

from app import models
from app.db import build_engine
from tests.conftest import ARTIFACTS
from tests.e2e.test_admin_dashboard import login, secrets, wait_for_pilot
from tests.support.participant import CORRECT_ANSWERS, Bot
from tests.support.server import LiveServer

pytestmark = pytest.mark.browser


def database_url(live_server: LiveServer) -> str:
    return live_server.env.get(
        "CALIB_DATABASE_URL", f"sqlite:///{(live_server.var_dir / 'calib.sqlite3').as_posix()}"
    )


def test_the_monitor_and_the_pilot_status_update_by_themselves(
    live_server: LiveServer,
    page,  # type: ignore[no-untyped-def]
) -> None:
    token = secrets(live_server)["admin_token"]
    wait_for_pilot(live_server, token)  # none of another test's runs still going
    login(page, live_server)
    page.evaluate("window.notReloaded = true")
    with httpx.Client(base_url=live_server.base_url, timeout=30) as http:
        bot = Bot(http, f"MON-{uuid.uuid4().hex[:8]}", mode="debug")
        pid = bot.start()["participant_id"]
        row = f'#monitor-table tr[data-id="{pid}"]'
        # The participant arrived after the page was drawn: the next poll shows them.
        page.wait_for_selector(f'{row}[data-step="0"]', timeout=15_000)
        assert "instructions" in page.locator(f"{row} td.step").inner_text()
        bot.call("POST", "/api/instructions", json={"answers": CORRECT_ANSWERS})
        page.wait_for_selector(f'{row}[data-step="1"]', timeout=15_000)
        assert "calibration" in page.locator(f"{row} td.step").inner_text()
        assert page.locator(f"{row} td.state").inner_text() == ""

    # Silent for 12 minutes: marked stalled.
    engine = build_engine(database_url(live_server))
    try:
        with Session(engine) as session:
            session.execute(
                update(models.Participant)
                .where(models.Participant.public_id == pid)
                .values(last_seen_at=datetime.now(UTC) - timedelta(minutes=12))
            )
            session.commit()
    finally:
        engine.dispose()
    page.wait_for_selector(f"{row}.stalled", timeout=15_000)
    assert page.locator(f"{row} td.state").inner_text() == "stalled"

    # The pilot's status follows its run, and its participants are counted.
    before = int(page.locator("#pilot-n").inner_text())
    started = httpx.post(
        f"{live_server.base_url}/api/admin/pilot",
        json={"n": 2},
        headers={"Authorization": f"Bearer {token}"},
    )
    assert started.status_code == 202 and started.json()["started"] is True
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline:
        text = page.locator("#pilot-status").inner_text()
        if text.startswith("Last run: 2 of 2 completed"):
            break
        time.sleep(0.5)
    else:
        raise AssertionError(f"the pilot's status stayed {text!r}")
    page.wait_for_function(
        f"Number(document.getElementById('pilot-n').textContent) >= {before + 2}", timeout=15_000
    )
    page.screenshot(path=str(ARTIFACTS / "admin-monitor.png"), full_page=True)
    assert page.evaluate("window.notReloaded") is True
    assert page.js_errors == []
