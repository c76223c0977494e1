"""The study page during a database outage: PostgreSQL stopped under a running server. The
page says the study is briefly unavailable (not "check your connection"), keeps the answer
on screen, and sends it once the database is back."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.conftest import ARTIFACTS
from tests.e2e.test_recovery import error_in_view, study_url, token_of
from tests.e2e.walk import consent, mark_points, pass_instructions, wait_step, watch_demos
from tests.support.postgres import start_server
from tests.support.requirements import unavailable
from tests.support.server import LiveServer

pytestmark = [pytest.mark.browser, pytest.mark.postgres, pytest.mark.slow]


def test_the_page_says_the_study_is_briefly_unavailable_and_sends_the_answer_after(
    tmp_path: Path, stimulus_bundle: Path, browser: Any
) -> None:
    try:
        database = start_server()
    except LookupError as exc:
        unavailable(str(exc))
    url = database.create_database()
    server = LiveServer(
        var_dir=tmp_path / "var",
        env={"CALIB_DATABASE_URL": url, "CALIB_STIMULI": str(stimulus_bundle)},
    )
    server.start()
    context = browser.new_context(viewport={"width": 1366, "height": 547})
    try:
        page = context.new_page()
        page.goto(study_url(server, "OUTAGEPAGE"))
        consent(page)
        pass_instructions(page)
        watch_demos(page)
        page.click("#calibration-next")
        wait_step(page, "estimate")
        chosen = mark_points(page)
        database.pause()
        page.click("#estimate-submit")
        error_in_view(page)
        message = page.locator("#error-text").inner_text()
        assert "briefly unavailable" in message, message
        assert "connection" not in message, message
        page.screenshot(path=str(ARTIFACTS / "outage-estimate.png"))
        # the marks stay on the board meanwhile
        wait_step(page, "estimate")
        database.resume()
        # Retry until the server's pool has replaced its dead connections.
        for _ in range(30):
            page.click("#error-retry")
            try:
                wait_step(page, "collaboration", timeout=2_000)
                break
            except Exception:  # noqa: BLE001 - still 503: the error is shown again
                error_in_view(page)
        wait_step(page, "collaboration")
        robot = page.locator("[data-screen=collaboration] [data-robot-name]").inner_text()
        headers = {"Authorization": f"Bearer {token_of(page)}"}
        with httpx.Client(base_url=server.base_url, headers=headers) as client:
            # the stored estimate is the one that was on screen
            replay = client.post(f"/api/robots/{robot}/estimate", json={"selected": sorted(chosen)})
            assert replay.status_code == 200, replay.text
        assert "Traceback" not in server.log()
    finally:
        context.close()
        server.stop()
        database.stop()
