"""A participant's whole study in headless Chromium, clicking as a person would, with a
screenshot of every step in test-artifacts/participant-flow/."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import httpx
import pytest

from app.vocabulary import LIKERT_STATEMENTS, STEP_LABELS
from planner.game import OBJECT_REWARD, ROUND_PENALTY
from tests.conftest import ARTIFACTS, CHROMIUM, CHROMIUM_ARGS
from tests.e2e.walk import COMPLETION_CODE, step_of, targets, wait_round, wait_step
from tests.support.participant import CORRECT_ANSWERS
from tests.support.server import LiveServer

pytestmark = [pytest.mark.browser, pytest.mark.slow]
SHOTS = ARTIFACTS / "participant-flow"


class Shots:
    def __init__(self, page: Any, folder: Path) -> None:
        self.page = page
        self.folder = folder
        self.n = 0
        folder.mkdir(parents=True, exist_ok=True)
        for old in folder.glob("[0-9][0-9]-*.png"):
            old.unlink()

    def __call__(self, name: str) -> None:
        self.n += 1
        self.page.screenshot(path=str(self.folder / f"{self.n:02d}-{name}.png"), full_page=True)


def test_a_participant_takes_the_whole_study(live_server: LiveServer, page) -> None:  # type: ignore[no-untyped-def]
    shot = Shots(page, SHOTS)
    started = page.goto(f"{live_server.base_url}/study?debug=1")
    assert started is not None and started.status == 200
    page.wait_for_selector("[data-screen=consent]:not([hidden])")
    shot("consent")
    assert page.locator("#consent-button").is_disabled()
    page.check("#consent-box")
    page.click("#consent-button")

    wait_step(page, "instructions")
    # A wrong answer first: the page marks it and the step stays.
    for question, answer in CORRECT_ANSWERS.items():
        choice = answer if question != "game" else "By letting the robot pick first"
        page.locator(f'fieldset[data-question="{question}"] input[value="{choice}"]').check()
    page.click("#quiz-submit")
    page.wait_for_selector("fieldset.missing[data-question=game]")
    shot("instructions-wrong-answer")
    page.locator(f'fieldset[data-question="game"] input[value="{CORRECT_ANSWERS["game"]}"]').check()
    page.click("#quiz-submit")

    token = None
    for round_number in range(3):
        wait_step(page, "calibration")
        robot = page.locator("[data-screen=calibration] [data-robot-name]").inner_text()
        for demo in range(4):
            button = page.locator(f"#demo-buttons [data-demo='{demo}']")
            assert button.is_enabled()
            if demo < 3:
                assert page.locator(f"#demo-buttons [data-demo='{demo + 1}']").is_disabled()
            button.click()
            if demo == 0:
                page.wait_for_timeout(600)
                shot(f"robot-{robot}-calibration-playing")
            page.wait_for_function(
                "n => document.querySelector('#study').dataset.demoPlayed === String(n)",
                arg=demo + 1,
                timeout=15_000,
            )
        page.wait_for_selector("#calibration-next:not([hidden])")
        shot(f"robot-{robot}-calibration-watched")
        page.click("#calibration-next")

        wait_step(page, "estimate")
        points = targets(page, "#estimate-canvas")
        assert len(points) in (25, 36)
        if round_number == 0:
            # The keyboard works too: arrows move between points, Space toggles.
            page.locator("#estimate-canvas").focus()
            page.keyboard.press("ArrowRight")
            page.keyboard.press("Space")
            assert sum(p["selected"] for p in targets(page, "#estimate-canvas")) == 1
            page.keyboard.press("Space")
            assert sum(p["selected"] for p in targets(page, "#estimate-canvas")) == 0
        for point in points[::4]:
            page.locator("#estimate-canvas").click(position={"x": point["px"], "y": point["py"]})
        # Clicking twice unselects.
        first = points[0]
        page.locator("#estimate-canvas").click(position={"x": first["px"], "y": first["py"]})
        chosen = [p["index"] for p in targets(page, "#estimate-canvas") if p["selected"]]
        assert chosen == [p["index"] for p in points[4::4]]
        if round_number == 0:
            # A reload and the back button land on the same stored step, marks and all.
            page.reload()
            assert wait_step(page, "estimate") == step_of(page)
            assert [p["index"] for p in targets(page, "#estimate-canvas") if p["selected"]] == (
                chosen
            )
            page.go_back()
            wait_step(page, "estimate")
            assert [p["index"] for p in targets(page, "#estimate-canvas") if p["selected"]] == (
                chosen
            )
            token = page.evaluate("Object.values(sessionStorage)[0]")
        shot(f"robot-{robot}-estimate")
        page.click("#estimate-submit")

        wait_step(page, "collaboration")
        shot(f"robot-{robot}-collaboration")
        while page.locator("#study").get_attribute("data-game-done") is None:
            objects = targets(page, "#game-canvas")
            assert objects, "no object to click"
            before = page.locator("#game-status").inner_text()
            if round_number == 1 and len(objects) == 4:
                # The first pick with the second robot by keyboard.
                page.locator("#game-canvas").focus()
                page.keyboard.press("ArrowLeft")
                page.keyboard.press("Enter")
            else:
                last = objects[-1]
                page.locator("#game-canvas").click(position={"x": last["px"], "y": last["py"]})
            wait_round(page, before)
        assert re.search(r"Team reward: -?\d", page.locator("#game-status").inner_text())
        # The running score states the rule the server scores by (planner/game.py).
        score = page.locator("#game-score").inner_text()
        assert f"× {OBJECT_REWARD:g}," in score and f"× −{ROUND_PENALTY:g})" in score, score
        shot(f"robot-{robot}-collaboration-done")
        page.click("#game-next")

        wait_step(page, "survey")
        # The progress line names the step as the server does (app/vocabulary.py).
        progress = page.locator("#progress-text").inner_text()
        assert progress.endswith(f"Robot {robot}: {STEP_LABELS['survey']}"), progress
        page.click("#survey-submit")
        assert page.locator("fieldset.missing").count() == 4
        # The statements, in order and word for word, are the server's (app/vocabulary.py).
        assert page.locator("#survey-form legend").all_inner_texts() == list(
            LIKERT_STATEMENTS.values()
        )
        for i, item in enumerate(("reachability", "predictability", "reliability", "trust")):
            page.locator(f'fieldset[data-item="{item}"] input[value="{i + 3}"]').check()
        shot(f"robot-{robot}-survey")
        page.click("#survey-submit")

    wait_step(page, "demographics")
    page.fill("#age", "34")
    page.select_option("#gender", "self-described")
    page.fill("#gender-self", "agender")
    page.fill("#feedback", "The animations were clear.")
    shot("demographics")
    page.click("#demographics-submit")

    wait_step(page, "done")
    page.wait_for_selector("#code-line:not([hidden])")
    code = page.locator("#completion-code").inner_text()
    assert COMPLETION_CODE.fullmatch(code), code
    shot("done")
    assert page.js_errors == []

    assert token
    session = httpx.get(
        f"{live_server.base_url}/api/session", headers={"Authorization": f"Bearer {token}"}
    ).json()
    assert session["status"] == "completed" and session["completion_code"] == code


def test_a_hit_preview_shows_the_description_and_stores_nothing(
    live_server: LiveServer, page
) -> None:  # type: ignore[no-untyped-def]
    page.goto(
        f"{live_server.base_url}/study?assignmentId=ASSIGNMENT_ID_NOT_AVAILABLE&hitId=H&"
        "turkSubmitTo=https%3A%2F%2Fworkersandbox.mturk.com"
    )
    assert "accept the HIT" in page.locator("main").inner_text()
    assert page.locator("script[type=module]").count() == 0
    page.screenshot(path=str(SHOTS / "preview.png"))


def test_a_small_window_is_stopped_before_anything_is_stored(
    live_server: LiveServer, browser
) -> None:  # type: ignore[no-untyped-def]
    context = browser.new_context(viewport={"width": 800, "height": 600})
    page = context.new_page()
    requests: list[str] = []
    page.on("request", lambda request: requests.append(request.url))
    page.goto(f"{live_server.base_url}/study?workerId=SMALL&assignmentId=A1&hitId=H")
    page.wait_for_selector("[data-screen=check]:not([hidden])")
    assert "800 × 600" in page.locator("#check-text").inner_text()
    SHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SHOTS / "browser-check.png"))
    assert not [url for url in requests if "/api/" in url]
    # Enlarging the window is enough: the check runs again on resize.
    page.set_viewport_size({"width": 1280, "height": 900})
    page.wait_for_selector("[data-screen=consent]:not([hidden])")
    context.close()


def test_the_study_runs_framed_inside_mturk(live_server: LiveServer, browser) -> None:  # type: ignore[no-untyped-def]
    """ExternalQuestion: MTurk's https page frames /study, with third-party cookies blocked;
    the page keeps its token in sessionStorage and sends it as a header."""
    framed_browser = browser.browser_type.launch(
        executable_path=CHROMIUM,
        headless=True,
        args=[
            *CHROMIUM_ARGS,
            # The fake MTurk page is "public", the test server local: allow the frame.
            "--disable-features=BlockInsecurePrivateNetworkRequests,"
            "PrivateNetworkAccessForNavigations,LocalNetworkAccessChecks",
            "--test-third-party-cookie-phaseout",
        ],
    )
    context = framed_browser.new_context(viewport={"width": 1280, "height": 1000})
    page = context.new_page()
    study = (
        f"{live_server.base_url}/study?workerId=FRAMED&assignmentId=AF1&hitId=HF&"
        "turkSubmitTo=https%3A%2F%2Fworkersandbox.mturk.com"
    )
    page.route(
        "https://workersandbox.mturk.com/**",
        lambda route: route.fulfill(
            content_type="text/html",
            body=f'<iframe id="q" src="{study}" width="1200" height="900"></iframe>',
        ),
    )
    page.goto("https://workersandbox.mturk.com/projects/x/tasks/y")
    frame = page.frame_locator("#q")
    frame.locator("#consent-box").check()
    frame.locator("#consent-button").click()
    frame.locator("[data-screen=instructions]:not([hidden])").wait_for()
    SHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SHOTS / "framed-in-mturk.png"))
    # Reloading the frame resumes the same participant at the stored step.
    page.evaluate("document.querySelector('#q').src = document.querySelector('#q').src")
    frame.locator("[data-screen=instructions]:not([hidden])").wait_for()
    assert frame.locator("#progress-text").inner_text().startswith("Step 1 of 15")
    context.close()
    framed_browser.close()


def _finish_over_the_api(base_url: str, worker: str, **extra: Any) -> dict[str, Any]:
    from tests.support.participant import Bot

    with httpx.Client(base_url=base_url, timeout=30) as client:
        bot = Bot(client, worker, **extra)
        bot.start()
        return bot.run()


def test_mturk_completion_submits_the_assignment(live_server: LiveServer, browser) -> None:  # type: ignore[no-untyped-def]
    done = _finish_over_the_api(
        live_server.base_url,
        "MTDONE",
        mode="sandbox",
        turk_submit_to="https://workersandbox.mturk.com",
    )
    context = browser.new_context(viewport={"width": 1280, "height": 900})
    page = context.new_page()
    submitted: list[str] = []

    def external_submit(route: Any) -> None:
        submitted.append(route.request.post_data or "")
        route.fulfill(content_type="text/html", body="<p>HIT submitted</p>")

    page.route("https://workersandbox.mturk.com/mturk/externalSubmit", external_submit)
    page.goto(
        f"{live_server.base_url}/study?workerId=MTDONE&assignmentId=A-MTDONE&hitId=H1&"
        "turkSubmitTo=https%3A%2F%2Fworkersandbox.mturk.com"
    )
    # Another browser: the consent is asked again, then the stored step (done) is shown.
    page.check("#consent-box")
    page.click("#consent-button")
    page.wait_for_selector("#code-line:not([hidden])")
    assert page.locator("#completion-code").inner_text() == done["completion_code"]
    page.screenshot(path=str(SHOTS / "mturk-done.png"))
    page.click("#mturk-form button[type=submit]")
    page.wait_for_url("https://workersandbox.mturk.com/mturk/externalSubmit")
    assert "assignmentId=A-MTDONE" in submitted[0]
    assert f"completion_code={done['completion_code']}" in submitted[0]

    # The same worker under another assignment gets a clear page, not a second run.
    page.goto(
        f"{live_server.base_url}/study?workerId=MTDONE&assignmentId=OTHER&hitId=H2&"
        "turkSubmitTo=https%3A%2F%2Fworkersandbox.mturk.com"
    )
    page.check("#consent-box")
    page.click("#consent-button")
    page.wait_for_selector("[data-screen=blocked]:not([hidden])")
    assert "already taken part" in page.locator("#blocked-text").inner_text()
    page.screenshot(path=str(SHOTS / "repeat-worker.png"))
    context.close()
