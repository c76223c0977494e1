"""Keyboard focus stays on the control the participant used: a demonstration's button
while it plays and after its buttons change, the game's board after a move, and the new
step's heading after a step changes (never the page's body)."""

from __future__ import annotations

from typing import Any

import pytest

from tests.e2e.walk import consent, pass_instructions, wait_round, wait_step
from tests.support.server import LiveServer

pytestmark = [pytest.mark.browser, pytest.mark.slow]


def focused(page: Any) -> str:
    return str(
        page.evaluate(
            "(() => { const el = document.activeElement;"
            " return el === document.body ? 'body' : el.id || el.dataset.demo !== undefined"
            " && `demo-${el.dataset.demo}` || el.tagName; })()"
        )
    )


def test_focus_stays_on_the_control_used(live_server: LiveServer, browser: Any) -> None:
    context = browser.new_context(viewport={"width": 1366, "height": 657})
    page = context.new_page()
    page.goto(f"{live_server.base_url}/study?workerId=KEYS&assignmentId=A-KEYS&hitId=H")
    consent(page)
    pass_instructions(page)
    wait_step(page, "calibration")
    for demo in range(4):
        page.locator(f"#demo-buttons [data-demo='{demo}']").focus()
        page.keyboard.press("Enter")
        assert focused(page) == f"demo-{demo}"
        page.wait_for_function(
            "n => document.querySelector('#study').dataset.demoPlayed === String(n)",
            arg=demo + 1,
            timeout=20_000,
        )
        # The buttons changed (Replay, the next one unlocked): focus is where it was.
        assert focused(page) == f"demo-{demo}"
    page.locator("#calibration-next:not([hidden])").wait_for()
    page.locator("#calibration-next").focus()
    page.keyboard.press("Enter")
    wait_step(page, "estimate")
    assert page.evaluate("document.activeElement.tagName") == "H2"
    assert page.evaluate("document.activeElement.closest('[data-screen]').dataset.screen") == (
        "estimate"
    )
    page.locator("#estimate-canvas").focus()
    page.keyboard.press("ArrowRight")
    page.keyboard.press("Space")
    page.locator("#estimate-submit").focus()
    page.keyboard.press("Enter")
    wait_step(page, "collaboration")
    assert focused(page) != "body"

    page.locator("#game-canvas").focus()
    while page.locator("#study").get_attribute("data-game-done") is None:
        before = page.locator("#game-status").inner_text()
        page.keyboard.press("ArrowRight")
        page.keyboard.press("Enter")
        wait_round(page, before)
        assert focused(page) == "game-canvas"
    context.close()
