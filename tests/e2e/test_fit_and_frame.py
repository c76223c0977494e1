"""The study where the field meets it: a 1366 x 768 laptop's browser (a 1366 x 657 window)
and MTurk's frame on that laptop (an iframe of 1366 x 547 in a page of another origin).
Every robot step shows its canvas, its status line and its button without scrolling; the
frame from a listed origin runs the whole study, an unlisted origin's frame gets nothing."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import quote

import pytest

from app.services.study.study_config import load_study_config
from tests.conftest import ARTIFACTS
from tests.e2e.walk import (
    IN_VIEW,
    consent,
    finish,
    out_of_view,
    pass_instructions,
    targets,
    walk_robots,
)
from tests.support.server import LiveServer, ParentPage

pytestmark = [pytest.mark.browser, pytest.mark.slow]
SHOTS = ARTIFACTS / "fit"
LAPTOP_WINDOW = {"width": 1366, "height": 657}
MTURK_FRAME = {"width": 1366, "height": 547}
SMALLEST = load_study_config(None).min_window


@pytest.fixture(scope="module")
def framing_server(
    tmp_path_factory: pytest.TempPathFactory, stimulus_bundle: Path, parent_page: ParentPage
) -> Iterator[LiveServer]:
    """A server that lets the parent page's localhost origin frame the study."""
    server = LiveServer(
        var_dir=tmp_path_factory.mktemp("framing-var"),
        env={
            "CALIB_STIMULI": str(stimulus_bundle),
            "CALIB_FRAME_ANCESTORS": parent_page.origin("localhost"),
        },
    )
    server.start()
    yield server
    server.stop()


def study_url(server: LiveServer, worker: str) -> str:
    return (
        f"{server.base_url}/study?workerId={worker}&assignmentId=A-{worker}&hitId=H-FIT&"
        "turkSubmitTo=https%3A%2F%2Fworkersandbox.mturk.com"
    )


def framed(parent: ParentPage, origin_host: str, src: str, size: dict[str, int]) -> str:
    return (
        f"{parent.origin(origin_host)}/frame?src={quote(src, safe='')}"
        f"&width={size['width']}&height={size['height']}"
    )


def submitted_page(route: Any) -> None:
    route.fulfill(content_type="text/html", body="<p>HIT submitted</p>")


@pytest.mark.parametrize("where", ["window", "frame", "smallest"])
def test_every_robot_step_fits_without_scrolling(
    where: str, framing_server: LiveServer, parent_page: ParentPage, browser: Any
) -> None:
    """``window``: a 1366 x 768 laptop's browser; ``frame``: MTurk's frame on it, from a
    listed origin, to the completion code; ``smallest``: the smallest window the browser
    check lets in."""
    viewport = SMALLEST if where == "smallest" else LAPTOP_WINDOW
    context = browser.new_context(viewport=viewport)
    context.route("https://workersandbox.mturk.com/**", submitted_page)
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    worker = f"FIT-{where.upper()}"
    if where != "frame":
        page.goto(study_url(framing_server, worker))
        scope = page
    else:
        page.goto(framed(parent_page, "localhost", study_url(framing_server, worker), MTURK_FRAME))
        frame = page.frame(name="study")
        assert frame is not None
        scope = frame
    SHOTS.mkdir(parents=True, exist_ok=True)
    problems: list[str] = []
    confirmed: list[str] = []

    def check(kind: str, robot: str) -> None:
        page.screenshot(path=str(SHOTS / f"{where}-robot-{robot}-{kind}.png"))
        problems.extend(f"robot {robot} {kind}: {p}" for p in out_of_view(scope, IN_VIEW[kind]))
        if where == "frame":
            box = page.locator("#study-frame").bounding_box()
            assert box and box["y"] + box["height"] <= LAPTOP_WINDOW["height"]
        if kind == "estimate" and not confirmed:
            confirmed.append(robot)
            empty_estimate_fits(robot)

    def empty_estimate_fits(robot: str) -> None:
        """The empty estimate's confirmation fits too: the marks taken off, Submit asks."""
        marked = [p for p in targets(scope, "#estimate-canvas") if p["selected"]]
        for point in marked:
            scope.locator("#estimate-canvas").click(position={"x": point["px"], "y": point["py"]})
        scope.locator("#estimate-submit").click()
        scope.locator("#estimate-empty:not([hidden])").wait_for()
        page.screenshot(path=str(SHOTS / f"{where}-robot-{robot}-estimate-empty.png"))
        selectors = ["#estimate-canvas", "#estimate-empty-back", "#estimate-empty-confirm"]
        problems.extend(f"robot {robot} empty estimate: {p}" for p in out_of_view(scope, selectors))
        scope.locator("#estimate-empty-back").click()
        for point in marked:
            scope.locator("#estimate-canvas").click(position={"x": point["px"], "y": point["py"]})

    consent(scope)
    pass_instructions(scope)
    walk_robots(scope, check)
    # The code shows only once the server has accepted every answer (POST /api/complete).
    finish(scope)
    page.screenshot(path=str(SHOTS / f"{where}-done.png"))
    assert problems == []
    assert errors == []
    context.close()


def test_a_frame_from_an_unlisted_origin_does_not_show_the_study(
    framing_server: LiveServer, parent_page: ParentPage, browser: Any
) -> None:
    context = browser.new_context(viewport=LAPTOP_WINDOW)
    page = context.new_page()
    src = study_url(framing_server, "FRAME-REFUSED")
    # The listed origin first, so the check below can tell a refusal from a broken page.
    page.goto(framed(parent_page, "localhost", src, MTURK_FRAME))
    listed = page.frame(name="study")
    assert listed is not None
    listed.locator("[data-screen=consent]:not([hidden])").wait_for()

    # 127.0.0.1:PORT is another origin of the same parent page, and not in the list.
    page.goto(framed(parent_page, "127.0.0.1", src, MTURK_FRAME))
    page.wait_for_load_state("load")
    refused = page.frame(name="study")
    assert refused is not None
    assert not refused.url.startswith(framing_server.base_url)
    assert page.frame_locator("#study-frame").locator("#study").count() == 0
    page.screenshot(path=str(SHOTS / "frame-refused.png"))
    context.close()
