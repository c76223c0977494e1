"""Failures always lead somewhere: the server stopped mid-step and started again, a stale
second tab, a double click, and the server's own "wait" answers (409 too_soon, 429)."""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import httpx
import pytest

from tests.conftest import ARTIFACTS
from tests.e2e.walk import (
    consent,
    mark_points,
    out_of_view,
    pass_instructions,
    play_demo,
    posts,
    step_of,
    targets,
    wait_round,
    wait_step,
    watch_demos,
)
from tests.support.participant import CORRECT_ANSWERS
from tests.support.server import LiveServer

pytestmark = [pytest.mark.browser, pytest.mark.slow]
SHOTS = ARTIFACTS / "recovery"
WINDOW = {"width": 1366, "height": 657}


@pytest.fixture(autouse=True)
def _shots() -> None:
    SHOTS.mkdir(parents=True, exist_ok=True)


def study_url(server: LiveServer, worker: str) -> str:
    return f"{server.base_url}/study?workerId={worker}&assignmentId=A-{worker}&hitId=H-REC"


def error_in_view(page: Any) -> str:
    """The error shown: inside the visible step, next to its button, in view, its retry
    button focused. Returns the retry button's label."""
    page.locator("#error:not([hidden])").wait_for(timeout=20_000)
    assert page.evaluate(
        "document.querySelector('[data-screen]:not([hidden]) .actions #error') !== null"
    )
    assert out_of_view(page, ["#error-text", "#error-retry"]) == []
    assert page.evaluate("document.activeElement.id") == "error-retry"
    return str(page.locator("#error-retry").inner_text())


def token_of(page: Any) -> str:
    return str(page.evaluate("Object.values(sessionStorage)[0]"))


def test_the_server_stopped_mid_step_and_started_again(
    start_live_server: Callable[..., LiveServer], browser: Any
) -> None:
    server = start_live_server()
    context = browser.new_context(viewport=WINDOW)
    page = context.new_page()
    page.goto(study_url(server, "RESTART"))
    consent(page)
    pass_instructions(page)
    wait_step(page, "calibration")
    for demo in range(3):
        play_demo(page, demo)
    # The last demonstration plays while the server is gone: its view report fails.
    page.locator("#demo-buttons [data-demo='3']").click()
    server.kill()
    page.wait_for_function("() => document.querySelector('#study').dataset.demoPlayed === '4'")
    assert error_in_view(page) == "Try again"
    assert page.locator("#demo-status").inner_text() != "Saving…"
    page.screenshot(path=str(SHOTS / "view-lost.png"))

    server = start_live_server(successor_of=server)
    page.click("#error-retry")
    page.locator("#calibration-next:not([hidden])").wait_for()
    page.click("#calibration-next")

    # An answer sent while the server is down is kept and sent again by the retry.
    chosen = mark_points(page)
    server.stop()
    page.click("#estimate-submit")
    error_in_view(page)
    page.screenshot(path=str(SHOTS / "answer-lost.png"))
    server = start_live_server(successor_of=server)
    page.click("#error-retry")
    wait_step(page, "collaboration")
    assert page.locator("#error").is_hidden()
    robot = page.locator("[data-screen=collaboration] [data-robot-name]").inner_text()
    headers = {"Authorization": f"Bearer {token_of(page)}"}
    with httpx.Client(base_url=server.base_url, headers=headers) as client:
        assert client.get("/api/session").json()["step"]["kind"] == "collaboration"
        replay = client.post(f"/api/robots/{robot}/estimate", json={"selected": sorted(chosen)})
        assert replay.status_code == 200, "the stored estimate is not the one on screen"
    context.close()


def test_a_stale_second_tab_goes_to_the_servers_step(live_server: LiveServer, browser: Any) -> None:
    context = browser.new_context(viewport=WINDOW)
    first = context.new_page()
    first.goto(study_url(live_server, "TWOTABS"))
    consent(first)
    pass_instructions(first)
    watch_demos(first)
    first.click("#calibration-next")
    wait_step(first, "estimate")
    # The same participant in a second tab (this browser has consented: no consent page).
    second = context.new_page()
    second.goto(study_url(live_server, "TWOTABS"))
    wait_step(second, "estimate")

    mark_points(first, every=4)
    first.click("#estimate-submit")
    wait_step(first, "collaboration")

    # The stale tab answers the step already passed, differently: the server refuses it.
    estimates = posts(second, "/estimate")
    mark_points(second, every=5)
    second.click("#estimate-submit")
    assert error_in_view(second) == "Go to my current step"
    # The stale tab's Submit, which could only be refused again, is disabled.
    assert second.locator("#estimate-submit").is_disabled()
    second.screenshot(path=str(SHOTS / "stale-tab.png"))
    second.click("#error-retry")
    wait_step(second, "collaboration")
    assert step_of(second) == step_of(first)
    assert second.locator("#error").is_hidden()
    # The refused answer was never sent again.
    assert len(estimates) == 1

    # The server's step shown, the buttons are enabled again (the next robot's estimate).
    assert second.locator("button[data-stale]").count() == 0
    assert not second.locator("#estimate-submit").is_disabled()
    context.close()


def test_a_double_click_presses_once(live_server: LiveServer, browser: Any) -> None:
    context = browser.new_context(viewport=WINDOW)
    page = context.new_page()
    instructions = posts(page, "/api/instructions")
    views = posts(page, "/views")
    estimates = posts(page, "/estimate")
    moves = posts(page, "/game/moves")
    surveys = posts(page, "/survey")
    page.goto(study_url(live_server, "DOUBLE"))
    consent(page)
    wait_step(page, "instructions")
    for question, answer in CORRECT_ANSWERS.items():
        page.locator(f'fieldset[data-question="{question}"] input[value="{answer}"]').check()
    page.dblclick("#quiz-submit")
    wait_step(page, "calibration")
    assert len(instructions) == 1
    for demo in range(4):
        page.dblclick(f"#demo-buttons [data-demo='{demo}']")
        page.wait_for_function(
            "n => document.querySelector('#study').dataset.demoPlayed === String(n)",
            arg=demo + 1,
            timeout=20_000,
        )
    page.locator("#calibration-next:not([hidden])").wait_for()
    assert [v["demo_index"] for v in views] == [0, 1, 2, 3]

    page.dblclick("#calibration-next")
    wait_step(page, "estimate")
    point = targets(page, "#estimate-canvas")[3]
    page.locator("#estimate-canvas").click(position={"x": point["px"], "y": point["py"]})
    assert [p["index"] for p in targets(page, "#estimate-canvas") if p["selected"]] == [
        point["index"]
    ]
    page.dblclick("#estimate-submit")
    wait_step(page, "collaboration")
    assert estimates == [{"selected": [point["index"]]}]

    while page.locator("#study").get_attribute("data-game-done") is None:
        rounds = len(moves)
        before = page.locator("#game-status").inner_text()
        objects = targets(page, "#game-canvas")
        page.locator("#game-canvas").dblclick(
            position={"x": objects[0]["px"], "y": objects[0]["py"]}
        )
        wait_round(page, before)
        assert len(moves) == rounds + 1
    page.dblclick("#game-next")
    wait_step(page, "survey")
    survey_step = step_of(page)
    for item in ("reachability", "predictability", "reliability", "trust"):
        page.locator(f'fieldset[data-item="{item}"] input[value="4"]').check()
    page.dblclick("#survey-submit")
    wait_step(page, "calibration")
    assert len(surveys) == 1
    # One step on from the survey, not two.
    assert int(step_of(page).split(":")[0]) == int(survey_step.split(":")[0]) + 1
    context.close()


def test_the_servers_wait_answers_are_waited_out_silently(
    live_server: LiveServer, browser: Any
) -> None:
    context = browser.new_context(viewport=WINDOW)
    page = context.new_page()
    shown = posts(page, "/api/events")
    answered: dict[str, int] = {"sessions": 0, "views": 0}

    def rate_limited_once(route: Any) -> None:
        answered["sessions"] += 1
        if answered["sessions"] == 1:
            route.fulfill(
                status=429,
                headers={"Retry-After": "1"},
                content_type="application/json",
                body=json.dumps({"detail": "Too many new sessions from this address."}),
            )
        else:
            route.continue_()

    def too_soon_once(route: Any) -> None:
        answered["views"] += 1
        if answered["views"] == 4:
            expected = {"index": 1, "total": 15, "kind": "calibration", "robot": "A"}
            detail = {"message": "too_soon", "expected": expected, "retry_after_ms": 1500}
            route.fulfill(
                status=409, content_type="application/json", body=json.dumps({"detail": detail})
            )
        else:
            route.continue_()

    page.route("**/api/sessions", rate_limited_once)
    page.route("**/views", too_soon_once)
    page.goto(study_url(live_server, "WAITED"))
    consent(page)
    pass_instructions(page)
    assert answered["sessions"] == 2
    wait_step(page, "calibration")
    for demo in range(4):
        play_demo(page, demo)
    # The last report is refused as too soon: the page waits and sends it again.
    page.wait_for_function("() => document.querySelector('#demo-status').textContent === 'Saving…'")
    page.locator("#calibration-next:not([hidden])").wait_for()
    assert answered["views"] == 5
    assert [e for e in shown if e.get("kind") == "error_shown"] == []
    assert page.locator("#error").is_hidden()
    context.close()
