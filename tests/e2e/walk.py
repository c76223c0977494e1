"""A participant's clicks through the study page, for the browser tests. Every helper takes
a Playwright Page or Frame (the study inside a parent page's iframe)."""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from typing import Any

from tests.support.participant import CORRECT_ANSWERS

# Sandbox and debug runs get TEST- codes, live runs CAL- codes.
COMPLETION_CODE = re.compile(r"(CAL|TEST)-[0-9A-Za-z]+")
# What a robot step shows together: per step, the selectors that must be in view.
IN_VIEW = {
    "calibration": ["#demo-canvas", "#demo-buttons", "#demo-status", "#calibration-next"],
    "probe": ["#probe-canvas", "#probe-count", "#probe-submit"],
    "estimate": ["#estimate-canvas", "#estimate-count", "#estimate-submit"],
    "collaboration": ["#game-canvas", "#game-score", "#game-status", "#game-next"],
    "survey": ["#survey-form", "#survey-feedback", "#survey-submit"],
}


def step_of(scope: Any) -> str:
    return str(scope.locator("#study").get_attribute("data-step") or "")


def wait_step(scope: Any, kind: str, timeout: float = 20_000) -> str:
    scope.wait_for_function(
        "kind => (document.querySelector('#study').dataset.ready || '').endsWith(':' + kind)",
        arg=kind,
        timeout=timeout,
    )
    return step_of(scope)


def targets(scope: Any, canvas: str) -> list[dict[str, Any]]:
    return list(json.loads(scope.locator(canvas).get_attribute("data-targets") or "[]"))


def robot_of(scope: Any, kind: str) -> str:
    return str(scope.locator(f"[data-screen={kind}] [data-robot-name]").inner_text())


def out_of_view(scope: Any, selectors: list[str]) -> list[str]:
    """What of ``selectors`` is not wholly inside the window (for a frame, the frame's own
    viewport), and whether the document scrolls: an empty list when all is in view."""
    return list(
        scope.evaluate(
            """selectors => {
              const problems = [];
              const root = document.scrollingElement;
              if (root.scrollHeight > innerHeight + 1 || root.scrollWidth > innerWidth + 1) {
                problems.push(`the page scrolls: ${root.scrollWidth} x ${root.scrollHeight} ` +
                  `in ${innerWidth} x ${innerHeight}`);
              }
              for (const selector of selectors) {
                const el = document.querySelector(selector);
                const r = el && el.getBoundingClientRect();
                if (!r || !r.width || !r.height) {
                  problems.push(`${selector} is not shown`);
                } else if (r.left < 0 || r.top < 0 || r.right > innerWidth + 0.5 ||
                           r.bottom > innerHeight + 0.5) {
                  const box = [r.left, r.top, r.right, r.bottom].map(Math.round).join(",");
                  problems.push(`${selector} at ${box} in ${innerWidth} x ${innerHeight}`);
                }
              }
              return problems;
            }""",
            selectors,
        )
    )


def consent(scope: Any) -> None:
    scope.locator("[data-screen=consent]:not([hidden])").wait_for()
    scope.locator("#consent-box").check()
    scope.locator("#consent-button").click()


def pass_instructions(scope: Any) -> None:
    wait_step(scope, "instructions")
    for question, answer in CORRECT_ANSWERS.items():
        scope.locator(f'fieldset[data-question="{question}"] input[value="{answer}"]').check()
    scope.locator("#quiz-submit").click()


def play_demo(scope: Any, demo: int) -> None:
    scope.locator(f"#demo-buttons [data-demo='{demo}']").click()
    scope.wait_for_function(
        "n => Number(document.querySelector('#study').dataset.demoPlayed) >= n",
        arg=demo + 1,
        timeout=20_000,
    )


def watch_demos(scope: Any) -> None:
    wait_step(scope, "calibration")
    for demo in range(4):
        play_demo(scope, demo)
    scope.locator("#calibration-next:not([hidden])").wait_for()


def mark_points(scope: Any, every: int = 4, kind: str = "estimate") -> list[int]:
    """Click every ``every``-th point of the estimate's board (or, ``kind="probe"``, of a
    probe's)."""
    wait_step(scope, kind)
    points = targets(scope, f"#{kind}-canvas")
    for point in points[::every]:
        scope.locator(f"#{kind}-canvas").click(position={"x": point["px"], "y": point["py"]})
    return [p["index"] for p in points[::every]]


def posts(page: Any, fragment: str) -> list[dict[str, Any]]:
    """The bodies of the POST requests whose URL contains ``fragment``, as they are sent."""
    bodies: list[dict[str, Any]] = []

    def seen(request: Any) -> None:
        if request.method == "POST" and fragment in request.url:
            bodies.append(json.loads(request.post_data or "{}"))

    page.on("request", seen)
    return bodies


def wait_round(scope: Any, before: str) -> None:
    """Until the round begun with the status line ``before`` is over: the next round's
    prompt, or the end of the game."""
    scope.wait_for_function(
        "before => document.querySelector('#study').dataset.gameDone === '1' || ("
        "/^Round/.test(document.querySelector('#game-status').textContent) && "
        "document.querySelector('#game-status').textContent !== before)",
        arg=before,
        timeout=15_000,
    )


def play_game(scope: Any) -> None:
    wait_step(scope, "collaboration")
    while scope.locator("#study").get_attribute("data-game-done") is None:
        objects = targets(scope, "#game-canvas")
        assert objects, "no object to click"
        before = scope.locator("#game-status").inner_text()
        last = objects[-1]
        scope.locator("#game-canvas").click(position={"x": last["px"], "y": last["py"]})
        wait_round(scope, before)


def rate(scope: Any) -> None:
    wait_step(scope, "survey")
    for i, item in enumerate(("reachability", "predictability", "reliability", "trust")):
        scope.locator(f'fieldset[data-item="{item}"] input[value="{i + 3}"]').check()


def finish(scope: Any) -> str:
    wait_step(scope, "demographics")
    scope.locator("#age").fill("41")
    scope.locator("#demographics-submit").click()
    wait_step(scope, "done")
    scope.locator("#code-line:not([hidden])").wait_for()
    code = str(scope.locator("#completion-code").inner_text())
    assert COMPLETION_CODE.fullmatch(code), code
    return code


def walk_robots(scope: Any, on_step: Callable[[str, str], None] = lambda kind, robot: None) -> None:
    """The three robots' steps, from the first calibration to the demographics; on each
    robot step, once it shows its button, ``on_step(kind, robot)``."""
    for _ in range(3):
        watch_demos(scope)
        robot = robot_of(scope, "calibration")
        on_step("calibration", robot)
        scope.locator("#calibration-next").click()
        mark_points(scope)
        on_step("estimate", robot)
        scope.locator("#estimate-submit").click()
        play_game(scope)
        on_step("collaboration", robot)
        scope.locator("#game-next").click()
        rate(scope)
        on_step("survey", robot)
        scope.locator("#survey-submit").click()
