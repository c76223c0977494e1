"""The participant's page draws a robot imported from its URDF: the Panda, alone in a
bundle, in headless Chromium in MTurk's frame on a laptop (an iframe of 1366 x 547 in a
page of another origin)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from tests.conftest import ARTIFACTS
from tests.e2e.test_fit_and_frame import MTURK_FRAME, framed, study_url
from tests.e2e.walk import (
    IN_VIEW,
    consent,
    out_of_view,
    pass_instructions,
    play_demo,
    robot_of,
    wait_step,
)
from tests.support.robots import write_panda_bundle
from tests.support.server import LiveServer, ParentPage

pytestmark = [pytest.mark.browser, pytest.mark.slow]

# The share of the canvas's pixels that are drawn (not transparent, not near white).
DRAWN = """selector => {
  const canvas = document.querySelector(selector);
  const data = canvas.getContext('2d').getImageData(0, 0, canvas.width, canvas.height).data;
  let drawn = 0;
  for (let i = 0; i < data.length; i += 4) {
    if (data[i + 3] > 0 && (data[i] < 235 || data[i + 1] < 235 || data[i + 2] < 235)) drawn++;
  }
  return drawn / (canvas.width * canvas.height);
}"""


@pytest.fixture(scope="module")
def panda_server(
    tmp_path_factory: pytest.TempPathFactory, parent_page: ParentPage
) -> Iterator[LiveServer]:
    """A server of a bundle with the Panda alone, which the parent page may frame."""
    bundle = write_panda_bundle(
        tmp_path_factory.mktemp("panda-page") / "stimuli.json", [], demos_per_robot=2
    )
    server = LiveServer(
        var_dir=tmp_path_factory.mktemp("panda-var"),
        env={
            "CALIB_STIMULI": str(bundle),
            "CALIB_FRAME_ANCESTORS": parent_page.origin("localhost"),
        },
    )
    server.start()
    yield server
    server.stop()


def test_the_page_draws_and_animates_the_panda_in_mturks_frame(
    panda_server: LiveServer, parent_page: ParentPage, browser: Any
) -> None:
    context = browser.new_context(viewport={"width": 1366, "height": 768})
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    try:
        page.goto(framed(parent_page, "localhost", study_url(panda_server, "WPANDA"), MTURK_FRAME))
        scope = page.frame(name="study")
        assert scope is not None
        consent(scope)
        pass_instructions(scope)
        wait_step(scope, "calibration")
        assert robot_of(scope, "calibration")
        at_rest = scope.evaluate(DRAWN, "#demo-canvas")
        still = scope.locator("#demo-canvas").screenshot()
        play_demo(scope, 0)
        played = scope.locator("#demo-canvas").screenshot()
        (ARTIFACTS / "panda").mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "panda" / "calibration.png"))
        assert at_rest > 0.02, at_rest  # the workspace and the arm at rest are drawn
        assert played != still  # the demonstration moved the arm
        play_demo(scope, 1)
        scope.locator("#calibration-next:not([hidden])").wait_for()
        assert out_of_view(scope, IN_VIEW["calibration"]) == []  # all of it, no scrolling
        assert errors == []
    finally:
        context.close()
