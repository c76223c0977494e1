"""Prolific in the browser: the completed participant sees the code and is sent to the
completion URL after a visible 5 s countdown (the link stays for a blocked redirect);
a participant screened out (the comprehension check failed as often as it is offered)
gets the study config's screen-out code and its redirect."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import pytest

from app.services.participant.answers import MAX_INSTRUCTION_ATTEMPTS
from app.services.study.study_config import DEFAULT_STUDY_CONFIG, load_study_config
from tests.conftest import ARTIFACTS
from tests.e2e.walk import consent, wait_step
from tests.support.participant import Bot
from tests.support.server import LiveServer

pytestmark = [pytest.mark.browser, pytest.mark.slow]
SHOTS = ARTIFACTS / "prolific"
PROLIFIC = "https://app.prolific.com/"
SCREEN_OUT = "NOPASS42"


@pytest.fixture(autouse=True)
def _shots() -> None:
    SHOTS.mkdir(parents=True, exist_ok=True)


def study_url(server: LiveServer, pid: str) -> str:
    return f"{server.base_url}/study?PROLIFIC_PID={pid}&STUDY_ID=S1&SESSION_ID=A-{pid}"


def prolific_pages(page: Any) -> list[str]:
    """Prolific's pages the page goes to, answered here (no network)."""
    reached: list[str] = []

    def answer(route: Any) -> None:
        reached.append(route.request.url)
        route.fulfill(content_type="text/html", body="<p>Prolific</p>")

    page.route(f"{PROLIFIC}**", answer)
    return reached


def test_completion_goes_to_prolific_after_a_countdown(live_server: LiveServer, page) -> None:  # type: ignore[no-untyped-def]
    with httpx.Client(base_url=live_server.base_url, timeout=30) as client:
        bot = Bot(client, "PRODONE", source="prolific")
        bot.start()
        done = bot.run()
    reached = prolific_pages(page)
    page.goto(study_url(live_server, "PRODONE"))
    consent(page)
    page.wait_for_selector("#prolific-line:not([hidden])")
    shown = time.monotonic()
    assert page.locator("#completion-code").inner_text() == done["completion_code"]
    # The link is there from the start, for a browser that blocks the redirect.
    assert page.locator("#prolific-link").get_attribute("href") == done["completion_url"]
    assert page.locator("#prolific-link").is_visible()
    countdown = page.locator("#prolific-countdown").inner_text()
    assert countdown in ("Returning to Prolific in 5 s.", "Returning to Prolific in 4 s."), (
        countdown
    )
    page.screenshot(path=str(SHOTS / "done-countdown.png"))
    page.wait_for_url(done["completion_url"], timeout=15_000)
    assert time.monotonic() - shown >= 3.5
    assert reached == [done["completion_url"]]


def screen_out_config(tmp_path: Path) -> Path:
    data = json.loads(DEFAULT_STUDY_CONFIG.read_text())
    data["prolific"]["screen_out_code"] = SCREEN_OUT
    path = tmp_path / "study_config.json"
    path.write_text(json.dumps(data))
    return path


def wrong_answers() -> dict[str, str]:
    return {
        q["id"]: next(c for c in q["choices"] if c != q["answer"])
        for q in load_study_config(None).data["comprehension"]
    }


def test_a_screened_out_participant_gets_the_screen_out_code(
    start_live_server: Callable[..., LiveServer], browser: Any, tmp_path: Path
) -> None:
    server = start_live_server(env={"CALIB_STUDY_CONFIG": str(screen_out_config(tmp_path))})
    url = f"{PROLIFIC}submissions/complete?cc={SCREEN_OUT}"
    context = browser.new_context(viewport={"width": 1366, "height": 657})
    page = context.new_page()
    reached = prolific_pages(page)
    page.goto(study_url(server, "PROQUIZ"))
    consent(page)
    wait_step(page, "instructions")
    # All but the last attempt the study accepts, failed (over the API, as this tab).
    token = page.evaluate("Object.values(sessionStorage)[0]")
    with httpx.Client(base_url=server.base_url, timeout=30) as client:
        for _ in range(MAX_INSTRUCTION_ATTEMPTS - 1):
            answer = client.post(
                "/api/instructions",
                json={"answers": wrong_answers()},
                headers={"Authorization": f"Bearer {token}"},
            )
            assert answer.status_code == 200 and answer.json()["screened_out"] is None
    # The last one, failed on the page.
    for question, choice in wrong_answers().items():
        page.locator(f'fieldset[data-question="{question}"] input[value="{choice}"]').check()
    page.click("#quiz-submit")
    page.locator("[data-screen=screened-out]:not([hidden])").wait_for()
    assert page.locator("#screened-code").inner_text() == SCREEN_OUT
    assert page.locator("#screened-prolific-link").get_attribute("href") == url
    assert page.locator("#screened-prolific-link").is_visible()
    assert page.locator("#screened-countdown").inner_text().startswith("Returning to Prolific in")
    assert page.evaluate("document.activeElement.tagName") == "H2"
    page.screenshot(path=str(SHOTS / "screened-out.png"))
    page.wait_for_url(url, timeout=15_000)
    assert reached == [url]

    # Coming back (the link again, a reload): still screened out, the quiz not offered.
    page.goto(study_url(server, "PROQUIZ"))
    page.locator("[data-screen=screened-out]:not([hidden])").wait_for()
    assert page.locator("#quiz-submit").is_hidden()
    assert page.locator("#screened-code").inner_text() == SCREEN_OUT
    context.close()


def test_a_screened_out_mturk_worker_is_asked_to_return_the_hit(
    live_server: LiveServer, page: Any
) -> None:
    page.goto(f"{live_server.base_url}/study?workerId=MTQUIZ&assignmentId=A-MTQUIZ&hitId=H")
    consent(page)
    wait_step(page, "instructions")
    token = page.evaluate("Object.values(sessionStorage)[0]")
    with httpx.Client(base_url=live_server.base_url, timeout=30) as client:
        for _ in range(MAX_INSTRUCTION_ATTEMPTS):
            client.post(
                "/api/instructions",
                json={"answers": wrong_answers()},
                headers={"Authorization": f"Bearer {token}"},
            )
    page.reload()
    page.locator("[data-screen=screened-out]:not([hidden])").wait_for()
    assert page.locator("#screened-code-line").is_hidden()
    assert page.locator("#screened-prolific-line").is_hidden()
    assert page.locator("#screened-return").inner_text() == "Please return the HIT."
