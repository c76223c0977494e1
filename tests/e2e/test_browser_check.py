"""The check before anything is stored: a phone is told plainly that the study needs a
desktop or laptop and that returning the task carries no penalty; a small window is told
its size and what to do, and the study starts once it is large enough."""

from __future__ import annotations

from typing import Any

import pytest

from tests.conftest import ARTIFACTS
from tests.support.server import LiveServer

pytestmark = [pytest.mark.browser]
SHOTS = ARTIFACTS / "browser-check"
IPHONE = (
    "Mozilla/5.0 (iPhone; CPU iPhone OS 17_4 like Mac OS X) AppleWebKit/605.1.15 "
    "(KHTML, like Gecko) Version/17.4 Mobile/15E148 Safari/604.1"
)


@pytest.mark.parametrize(
    ("query", "way_out"),
    [
        ("workerId=PHONE&assignmentId=A-PHONE&hitId=H", "return the HIT without penalty"),
        (
            "PROLIFIC_PID=PHONE&STUDY_ID=S&SESSION_ID=A-PHONE",
            "return the study on Prolific without penalty",
        ),
    ],
)
def test_a_phone_is_told_to_use_a_computer_and_that_it_may_return_the_task(
    query: str, way_out: str, live_server: LiveServer, browser: Any
) -> None:
    context = browser.new_context(
        viewport={"width": 390, "height": 844}, user_agent=IPHONE, is_mobile=True, has_touch=True
    )
    page = context.new_page()
    requests: list[str] = []
    page.on("request", lambda request: requests.append(request.url))
    page.goto(f"{live_server.base_url}/study?{query}")
    page.wait_for_selector("[data-screen=check]:not([hidden])")
    text = page.locator("[data-screen=check]").inner_text()
    assert "phone" in text and "desktop or laptop" in text
    assert way_out in text
    # A phone does not become a computer by pressing a button.
    assert page.locator("#check-again").is_hidden()
    assert not [url for url in requests if "/api/" in url]
    SHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SHOTS / f"phone-{query.split('=')[0]}.png"))
    context.close()


def test_a_small_window_may_check_again_and_starts_when_large_enough(
    live_server: LiveServer, browser: Any
) -> None:
    context = browser.new_context(viewport={"width": 900, "height": 420})
    page = context.new_page()
    page.goto(f"{live_server.base_url}/study?workerId=SMALLER&assignmentId=A-S&hitId=H")
    page.wait_for_selector("[data-screen=check]:not([hidden])")
    text = page.locator("[data-screen=check]").inner_text()
    assert "900 × 420" in text and "return the HIT without penalty" in text
    assert page.locator("#check-again").is_visible()
    minimum = page.evaluate(
        "[Number(document.querySelector('#study').dataset.minWidth),"
        " Number(document.querySelector('#study').dataset.minHeight)]"
    )
    # What the robot steps need, and no more than MTurk's frame on a 1366 x 768 laptop has.
    assert minimum[0] <= 1000 and minimum[1] <= 500
    page.set_viewport_size({"width": minimum[0], "height": minimum[1]})
    page.wait_for_selector("[data-screen=consent]:not([hidden])")
    context.close()
