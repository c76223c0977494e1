"""The adaptive participant where the field meets it (docs/protocol.md, section 9): the
whole study inside MTurk's frame (an iframe of 1366 x 547 in a page of another origin),
and the server stopped in the middle of a probe and while a demonstration is planned,
then started again."""

from __future__ import annotations

import contextlib
import json
import os
import signal
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any
from urllib.parse import quote

import pytest
from sqlalchemy import create_engine, select

from app.models import DemoView, PlannedDemo, Probe
from app.services.study.study_config import DEFAULT_STUDY_CONFIG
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
    targets,
    wait_step,
)
from tests.support.server import LiveServer, ParentPage

pytestmark = [pytest.mark.browser, pytest.mark.slow]
SHOTS = ARTIFACTS / "adaptive-field"
LIVE_CONFIG = Path(__file__).resolve().parents[1] / "support" / "adaptive-config.json"
LAPTOP_WINDOW = {"width": 1366, "height": 657}
MTURK_FRAME = {"width": 1366, "height": 547}
DEMOS = 4
# The robots the tests' planner config plans live (the others always fall back).
PLANNED_ROBOTS = set(json.loads(LIVE_CONFIG.read_text())["robots"])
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


# -- the server stopped and started again ----------------------------------------------------


def error_in_view(scope: Any) -> str:
    """The error shown next to the step's button, in view, its retry button focused.
    Returns the retry button's label."""
    scope.locator("#error:not([hidden])").wait_for(timeout=20_000)
    assert scope.evaluate(
        "document.querySelector('[data-screen]:not([hidden]) .actions #error') !== null"
    )
    assert out_of_view(scope, ["#error-text", "#error-retry"]) == []
    assert scope.evaluate("document.activeElement.id") == "error-retry"
    return str(scope.locator("#error-retry").inner_text())


def selected(scope: Any, kind: str) -> list[int]:
    return [p["index"] for p in targets(scope, f"#{kind}-canvas") if p["selected"]]


def calibrate(scope: Any, first: int = 0) -> None:
    """A robot's calibration from the calibration step of demonstration ``first``: each
    demonstration played, each probe answered, up to the estimate."""
    for demo in range(first, DEMOS):
        wait_step(scope, "calibration")
        assert scope.locator("#demo-buttons [data-demo]").count() == demo + 1
        play_demo(scope, demo)
        scope.locator("#calibration-next:not([hidden])").wait_for()
        scope.click("#calibration-next")
        if demo < DEMOS - 1:
            mark_points(scope, every=3 + demo, kind="probe")
            scope.click("#probe-submit")


def after_calibration(scope: Any) -> None:
    """The estimate, the game and the survey of the robot whose calibration is over."""
    mark_points(scope)
    scope.click("#estimate-submit")
    play_game(scope)
    scope.click("#game-next")
    rate(scope)
    scope.click("#survey-submit")


def to_first_probe(page: Any, server: LiveServer, worker: str) -> tuple[str, int]:
    """A new participant up to the first probe of the first robot planned live (robots
    the tests' planner config does not cover, taken whole before it); returns that robot
    and how many robots came before it."""
    page.goto(study_url(server, worker))
    consent(page)
    pass_instructions(page)
    for before in range(3):
        wait_step(page, "calibration")
        robot = page.locator("[data-screen=calibration] [data-robot-name]").inner_text()
        if robot in PLANNED_ROBOTS:
            play_demo(page, 0)
            page.locator("#calibration-next:not([hidden])").wait_for()
            page.click("#calibration-next")
            wait_step(page, "probe")
            return robot, before
        calibrate(page)
        after_calibration(page)
    raise AssertionError("no robot of the study is planned live")


def probe_answers(server: LiveServer, robot: str | None = None) -> dict[Any, list[bool]]:
    """The stored probes: per (robot, probe), or per probe of ``robot``, each query
    point's answer in order."""
    stored: dict[Any, list[bool]] = {}
    for name, probe, _, chosen in sorted(
        rows(server, Probe.robot, Probe.probe, Probe.query_index, Probe.selected)
    ):
        if robot is None or name == robot:
            stored.setdefault(probe if robot else (name, probe), []).append(chosen)
    return stored


def test_the_server_stopped_mid_probe_and_started_again(
    start_live_server: Callable[..., LiveServer], tmp_path: Path, browser: Any
) -> None:
    server = start_live_server(env=adaptive_env(tmp_path))
    context = browser.new_context(viewport=LAPTOP_WINDOW)
    page = context.new_page()
    sent: list[tuple[str, Any]] = []

    def seen(request: Any) -> None:
        if request.method == "POST" and request.url.endswith("/probe"):
            sent.append((request.url.rsplit("/", 2)[-2], json.loads(request.post_data)))

    page.on("request", seen)
    served: list[Any] = []
    served_demos(page, served)
    robot, _ = to_first_probe(page, server, "ADAPT-PROBE-STOP")
    chosen = mark_points(page, every=3, kind="probe")
    n_points = len(targets(page, "#probe-canvas"))

    # The server goes (a deploy) with the points marked; the participant submits.
    server.stop()
    page.click("#probe-submit")
    assert error_in_view(page) == "Try again"
    page.screenshot(path=str(SHOTS / "probe-server-gone.png"))
    # The marks are still on the board, and the count says so.
    assert selected(page, "probe") == sorted(chosen)
    assert page.locator("#probe-count").inner_text() == (
        f"{len(chosen)} of {n_points} points selected."
    )
    assert probe_answers(server, robot) == {}

    server = start_live_server(successor_of=server)
    page.click("#error-retry")
    wait_step(page, "calibration")
    assert page.locator("#error").is_hidden()
    # Sent twice (the first never arrived), stored once: the marks on the board.
    assert [body for name, body in sent if name == robot] == [{"selected": sorted(chosen)}] * 2
    expected = [i in chosen for i in range(n_points)]
    assert probe_answers(server, robot) == {1: expected}
    # The next demonstration arrives, resolved (planned, or the recorded fallback).
    (row,) = rows(server, PlannedDemo, where=PlannedDemo.robot == robot)
    assert (row.robot, row.demo_index, row.status in ("planned", "fallback")) == (robot, 1, True)
    if row.status == "planned":
        assert served[-1][0] == robot and served[-1][1][1]["ee"] == row.demo["ee"]
    assert page.locator("#demo-buttons [data-demo]").count() == 2
    play_demo(page, 1)
    page.locator("#calibration-next:not([hidden])").wait_for()

    # The server goes again as the next probe's board loads: the page says so, and the
    # board of the probe before is not there to be submitted as this one.
    server.stop()
    page.click("#calibration-next")
    assert error_in_view(page) == "Try again"
    page.screenshot(path=str(SHOTS / "probe-not-loaded.png"))
    page.click("#probe-submit")
    server = start_live_server(successor_of=server)
    page.click("#error-retry")
    wait_step(page, "probe")
    assert selected(page, "probe") == []
    assert len([name for name, _ in sent if name == robot]) == 2
    assert probe_answers(server, robot) == {1: expected}
    second = mark_points(page, every=5, kind="probe")
    page.click("#probe-submit")
    calibrate(page, first=2)
    wait_step(page, "estimate")
    stored = probe_answers(server, robot)
    assert set(stored) == set(range(1, DEMOS))
    assert stored[2] == [i in second for i in range(n_points)]
    context.close()


def solver_processes(server: LiveServer) -> list[int]:
    """The server's solver processes (its pool's forkserver and the workers it forked)."""
    assert server.process is not None
    group = server.process.pid
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == group:
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            command = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        if int(fields[2]) == group and b"multiprocessing.forkserver" in command:
            found.append(int(entry.name))
    return found


@pytest.fixture
def paused() -> Iterator[list[int]]:
    """Processes to pause (SIGSTOP), let go again at the end (SIGCONT) if still there."""
    pids: list[int] = []
    yield pids
    for pid in pids:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGCONT)


def test_the_server_stopped_while_a_demonstration_is_planned(
    start_live_server: Callable[..., LiveServer],
    tmp_path: Path,
    browser: Any,
    paused: list[int],
) -> None:
    server = start_live_server(env=adaptive_env(tmp_path))
    context = browser.new_context(viewport=LAPTOP_WINDOW)
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    robot, before = to_first_probe(page, server, "ADAPT-PLAN-STOP")
    chosen = mark_points(page, every=4, kind="probe")
    n_points = len(targets(page, "#probe-canvas"))

    # The solvers are paused, so the plan the probe asks for is still being computed when
    # the server crashes: the probe is stored, its demonstration pending.
    paused.extend(solver_processes(server))
    assert paused, "no solver process found"
    for pid in paused:
        os.kill(pid, signal.SIGSTOP)
    page.click("#probe-submit")
    mine = (PlannedDemo.robot == robot) & (PlannedDemo.demo_index == 1)
    until(page, lambda: rows(server, PlannedDemo.status, where=mine), "the probe stored")
    assert rows(server, PlannedDemo.status, PlannedDemo.reason, where=mine) == [("pending", None)]
    server.kill()
    assert error_in_view(page) == "Try again"
    page.screenshot(path=str(SHOTS / "plan-server-gone.png"))

    server = start_live_server(successor_of=server)
    demonstrations = Held(context, "**/api/robots/*/demonstrations")
    try:
        page.click("#error-retry")
        demonstrations.wait(page, 1)
        # The probe was stored: the page is on the next calibration step, and nothing of
        # the previous one is there to press while its demonstration comes.
        assert page.locator("[data-screen=calibration]").is_visible()
        assert page.locator("#calibration-next").is_hidden()
        assert page.locator("#demo-buttons [data-demo]").count() == 0
        status = page.locator("#demo-status").inner_text()
        assert "demonstration" in status and "watched" not in status, status
        page.screenshot(path=str(SHOTS / "plan-waiting.png"))
    finally:
        demonstrations.close()
    # The pending plan is taken over by the restarted server once it is stale.
    wait_step(page, "calibration", timeout=(BUDGET_S + 30) * 1000)
    row = next(r for r in rows(server, PlannedDemo) if r.robot == robot)
    assert row.status in ("planned", "fallback") and row.attempts == 2
    assert probe_answers(server, robot) == {1: [i in chosen for i in range(n_points)]}
    calibrate(page, first=1)
    after_calibration(page)
    for _ in range(2 - before):
        calibrate(page)
        after_calibration(page)
    finish(page)
    assert errors == []
    planned = rows(server, PlannedDemo.robot, PlannedDemo.demo_index, PlannedDemo.status)
    assert len(planned) == 3 * (DEMOS - 1)
    assert {status for *_, status in planned} <= {"planned", "fallback"}
    assert len(probe_answers(server)) == 3 * (DEMOS - 1)
    context.close()
