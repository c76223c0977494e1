"""An adaptive participant's study in headless Chromium (docs/protocol.md, section 9):
a calibration step per demonstration, a probe before each after the first, and the
demonstrations planned live from the probes, played as the pre-generated ones are."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import create_engine, select

from app.models import PlannedDemo, Probe
from app.services.study.study_config import DEFAULT_STUDY_CONFIG
from tests.e2e.walk import (
    consent,
    finish,
    mark_points,
    out_of_view,
    pass_instructions,
    play_demo,
    play_game,
    rate,
    step_of,
    wait_step,
)
from tests.support.server import LiveServer

pytestmark = [pytest.mark.browser, pytest.mark.slow]
LIVE_CONFIG = Path(__file__).resolve().parents[1] / "support" / "adaptive-config.json"


def test_an_adaptive_participant_takes_the_study_in_the_browser(
    start_live_server: Callable[..., LiveServer], tmp_path: Path, browser: Any
) -> None:
    config = json.loads(DEFAULT_STUDY_CONFIG.read_text())
    config["conditions"] = ["adaptive"]
    study = tmp_path / "study.json"
    study.write_text(json.dumps(config))
    server = start_live_server(
        env={
            "CALIB_STUDY_CONFIG": str(study),
            "CALIB_ADAPTIVE_CONFIG": str(LIVE_CONFIG),
            "CALIB_ADAPTIVE_BUDGET_S": "10",
        }
    )
    # A 1366 x 768 laptop's browser: the probe's board fits without scrolling.
    context = browser.new_context(viewport={"width": 1366, "height": 657})
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    try:
        page.goto(f"{server.base_url}/study?debug=1")
        consent(page)
        pass_instructions(page)
        for _ in range(3):
            for demo in range(4):
                wait_step(page, "calibration")
                # The step total counts the participant's own steps, probes included.
                index = int(step_of(page).split(":")[0])
                progress = page.locator("#progress-text").inner_text()
                assert progress.startswith(f"Step {index + 1} of 33 · "), progress
                buttons = page.locator("#demo-buttons [data-demo]")
                assert buttons.count() == demo + 1  # the demonstrations reached so far
                play_demo(page, demo)
                page.locator("#calibration-next:not([hidden])").wait_for()
                page.click("#calibration-next")
                if demo < 3:
                    wait_step(page, "probe")
                    progress = page.locator("#progress-text").inner_text()
                    assert progress.startswith(f"Step {index + 2} of 33 · "), progress
                    assert (
                        out_of_view(page, ["#probe-canvas", "#probe-count", "#probe-submit"]) == []
                    )
                    mark_points(page, every=3 + demo, kind="probe")
                    page.click("#probe-submit")
            mark_points(page)
            page.click("#estimate-submit")
            play_game(page)
            page.click("#game-next")
            rate(page)
            page.click("#survey-submit")
        finish(page)
        assert page.locator("#progress-text").inner_text().startswith("Step 33 of 33 · ")
        assert errors == []
    finally:
        context.close()
    url = server.env.get("CALIB_DATABASE_URL") or f"sqlite:///{server.var_dir / 'calib.sqlite3'}"
    engine = create_engine(url)
    with engine.connect() as db:
        planned = db.execute(select(PlannedDemo.robot, PlannedDemo.status)).all()
        probes = db.execute(select(Probe.id)).all()
    engine.dispose()
    assert len(planned) == 9 and len(probes) > 0
    assert {status for robot, status in planned if robot in ("A", "B")} <= {"planned", "fallback"}
    assert any(status == "planned" for _, status in planned)
