"""The adaptive participant where the field meets it (docs/protocol.md, section 9): the
whole study inside MTurk's frame (an iframe of 1366 x 547 in a page of another origin)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any
from urllib.parse import quote

import pytest
from sqlalchemy import create_engine, select

from app.models import DemoView, PlannedDemo
from app.services.study_config import DEFAULT_STUDY_CONFIG
from tests.conftest import ARTIFACTS
from tests.e2e.walk import (
    IN_VIEW,
    consent,
    finish,
    mark_points,
    out_of_view,
    pass_instructions,
    play_demo,
    play_game,
    rate,
    wait_step,
)
from tests.support.server import LiveServer, ParentPage

pytestmark = [pytest.mark.browser, pytest.mark.slow]
SHOTS = ARTIFACTS / "adaptive-field"
LIVE_CONFIG = Path(__file__).resolve().parents[1] / "support" / "adaptive-config.json"
LAPTOP_WINDOW = {"width": 1366, "height": 657}
MTURK_FRAME = {"width": 1366, "height": 547}
DEMOS = 4
BUDGET_S = 10


@pytest.fixture(autouse=True)
def _shots() -> None:
    SHOTS.mkdir(parents=True, exist_ok=True)


def adaptive_env(tmp_path: Path, **extra: str) -> dict[str, str]:
    """A study of the adaptive condition alone, planned with the tests' small config."""
    config = json.loads(DEFAULT_STUDY_CONFIG.read_text())
    config["conditions"] = ["adaptive"]
    study = tmp_path / "study.json"
    study.write_text(json.dumps(config))
    return {
        "CALIB_STUDY_CONFIG": str(study),
        "CALIB_ADAPTIVE_CONFIG": str(LIVE_CONFIG),
        "CALIB_ADAPTIVE_BUDGET_S": str(BUDGET_S),
        **extra,
    }


def study_url(server: LiveServer, worker: str) -> str:
    return (
        f"{server.base_url}/study?workerId={worker}&assignmentId=A-{worker}&hitId=H-ADAPT&"
        "turkSubmitTo=https%3A%2F%2Fworkersandbox.mturk.com"
    )


def framed(parent: ParentPage, src: str, size: dict[str, int]) -> str:
    return (
        f"{parent.origin('localhost')}/frame?src={quote(src, safe='')}"
        f"&width={size['width']}&height={size['height']}"
    )


def submitted_page(route: Any) -> None:
    route.fulfill(content_type="text/html", body="<p>HIT submitted</p>")


def rows(server: LiveServer, *columns: Any, where: Any = None) -> list[Any]:
    url = server.env.get("CALIB_DATABASE_URL") or f"sqlite:///{server.var_dir / 'calib.sqlite3'}"
    engine = create_engine(url)
    query = select(*columns) if where is None else select(*columns).where(where)
    try:
        with engine.connect() as db:
            return list(db.execute(query).all())
    finally:
        engine.dispose()


def until(page: Any, condition: Callable[[], object], what: str, tries: int = 1000) -> None:
    """Wait for ``condition`` (checked every 20 ms of the page's time, ``tries`` times)."""
    for _ in range(tries):
        if condition():
            return
        page.wait_for_timeout(20)
    raise AssertionError(f"never happened: {what}")


class Held:
    """Requests matching a pattern, held by the browser until released: the page's state
    while it waits for the server can be looked at without a race."""

    def __init__(self, context: Any, pattern: str) -> None:
        self.context = context
        self.pattern = pattern
        self.routes: list[Any] = []
        self.bodies: list[Any] = []
        context.route(pattern, self._hold)

    def _hold(self, route: Any) -> None:
        self.routes.append(route)
        self.bodies.append(json.loads(route.request.post_data or "null"))

    def wait(self, page: Any, count: int) -> None:
        until(page, lambda: len(self.routes) >= count, f"{count} request(s) to {self.pattern}")

    def release(self) -> None:
        while self.routes:
            self.routes.pop(0).continue_()

    def close(self) -> None:
        self.release()
        self.context.unroute(self.pattern, self._hold)


def served_demos(scope: Any, responses: list[Any]) -> None:
    """Record the demonstrations the page is served (each GET .../demonstrations)."""

    def seen(response: Any) -> None:
        if response.url.endswith("/demonstrations") and response.ok:
            robot = response.url.rsplit("/", 2)[-2]
            responses.append((robot, response.json()["demos"]))

    scope.on("response", seen)


def test_an_adaptive_participant_takes_the_study_in_mturks_frame(
    start_live_server: Callable[..., LiveServer],
    tmp_path: Path,
    parent_page: ParentPage,
    browser: Any,
) -> None:
    server = start_live_server(
        env=adaptive_env(tmp_path, CALIB_FRAME_ANCESTORS=parent_page.origin("localhost"))
    )
    context = browser.new_context(viewport=LAPTOP_WINDOW)
    context.route("https://workersandbox.mturk.com/**", submitted_page)
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    served: list[Any] = []
    served_demos(page, served)
    page.goto(framed(parent_page, study_url(server, "ADAPT-FRAME"), MTURK_FRAME))
    frame = page.frame(name="study")
    assert frame is not None
    problems: list[str] = []

    def check(kind: str, where: str, selectors: list[str] | None = None) -> None:
        shown = IN_VIEW[kind] if selectors is None else selectors
        problems.extend(f"{where} {kind}: {p}" for p in out_of_view(frame, shown))
        box = page.locator("#study-frame").bounding_box()
        assert box and box["y"] + box["height"] <= LAPTOP_WINDOW["height"]

    probes = Held(context, "**/api/robots/*/probe")
    try:
        consent(frame)
        pass_instructions(frame)
        for _ in range(3):
            for demo in range(DEMOS):
                wait_step(frame, "calibration")
                robot = frame.locator("[data-screen=calibration] [data-robot-name]").inner_text()
                where = f"robot {robot} demo {demo}"
                assert frame.locator("#demo-buttons [data-demo]").count() == demo + 1
                # Before the demonstration has played: no Continue yet.
                check("calibration", where, IN_VIEW["calibration"][:-1])
                assert frame.locator("#calibration-next").is_hidden()
                play_demo(frame, demo)
                frame.locator("#calibration-next:not([hidden])").wait_for()
                check("calibration", where)
                frame.click("#calibration-next")
                if demo == DEMOS - 1:
                    break
                wait_step(frame, "probe")
                check("probe", where)
                chosen = mark_points(frame, every=3 + demo, kind="probe")
                check("probe", where)
                frame.click("#probe-submit")
                # While the next demonstration is planned the page says so, in view, and
                # the button takes no second press.
                probes.wait(page, 1)
                page.screenshot(path=str(SHOTS / f"frame-{robot}-probe-{demo + 1}-waiting.png"))
                count = frame.locator("#probe-count").inner_text()
                assert "next demonstration" in count, count
                assert frame.locator("#probe-submit").get_attribute("aria-disabled") == "true"
                check("probe", f"{where} (waiting)")
                assert probes.bodies[-1] == {"selected": sorted(chosen)}
                probes.release()
            mark_points(frame)
            check("estimate", f"robot {robot}")
            frame.click("#estimate-submit")
            play_game(frame)
            frame.click("#game-next")
            rate(frame)
            frame.click("#survey-submit")
        finish(frame)
        page.screenshot(path=str(SHOTS / "frame-done.png"))
    finally:
        probes.close()
        context.close()
    assert problems == []
    assert errors == []
    planned = rows(server, PlannedDemo.robot, PlannedDemo.demo_index, PlannedDemo.status)
    assert len(planned) == 3 * (DEMOS - 1)
    assert {status for *_, status in planned} <= {"planned", "fallback"}
    assert any(status == "planned" for *_, status in planned)
    # Each demonstration was played to its end; each planned one is the one the page was
    # served.
    views = rows(server, DemoView.robot, DemoView.demo_index, where=DemoView.complete)
    assert {(robot, t) for robot, t in views} == {(r, t) for r in "ABC" for t in range(DEMOS)}
    demos = {(r.robot, r.demo_index): r.demo for r in rows(server, PlannedDemo) if r.demo}
    for (robot, t), demo in demos.items():
        shown = [d for r, d in served if r == robot and len(d) > t]
        assert shown and all(d[t]["ee"] == demo["ee"] for d in shown), (robot, t)
