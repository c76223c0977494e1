"""The researcher's views in headless Chromium: a participant's estimates drawn over the
true reachable workspace with their IoU (and the game replay), the analysis page's toggle
between the pooled and the per-participant view, and the dashboard at a phone's width."""

from __future__ import annotations

import json
import re
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import pytest
from playwright.sync_api import expect

from app.services.study.study_config import DEFAULT_STUDY_CONFIG
from tests.conftest import ARTIFACTS
from tests.e2e.test_admin_dashboard import image_loaded, login, secrets
from tests.support.participant import Bot
from tests.support.server import LiveServer

pytestmark = pytest.mark.browser

ADMIN_PAGES = (
    "/admin",
    "/admin/participants",
    "/admin/stimuli",
    "/admin/analysis",
    "/admin/power",
    "/admin/hits",
    "/admin/exports",
)
NAV = ("Overview", "Participants", "Stimuli", "Analysis", "Power", "HITs", "Exports")


def completed_participant(live_server: LiveServer) -> str:
    """A debug participant taken through the whole study over HTTP; their public id."""
    with httpx.Client(base_url=live_server.base_url, timeout=60) as http:
        bot = Bot(http, f"VIEW-{uuid.uuid4().hex[:8]}", mode="debug")
        bot.run()
        return str(bot.session["participant_id"])


def admin_get(live_server: LiveServer, path: str) -> Any:
    token = secrets(live_server)["admin_token"]
    response = httpx.get(
        f"{live_server.base_url}{path}", headers={"Authorization": f"Bearer {token}"}, timeout=60
    )
    response.raise_for_status()
    return response.json()


def test_the_participant_page_draws_each_estimate_over_the_truth(
    live_server: LiveServer,
    page,  # type: ignore[no-untyped-def]
) -> None:
    pid = completed_participant(live_server)
    detail = admin_get(live_server, f"/api/admin/participants/{pid}")
    login(page, live_server)
    page.goto(f"{live_server.base_url}/admin/participants/{pid}")
    page.wait_for_selector("#estimates[data-ready=true]")
    figures = page.locator("#estimate-panels figure.estimate")
    assert figures.count() == len(detail["robots"]) == 3
    for robot in detail["robots"]:
        figure = page.locator(f'#estimate-panels figure[data-robot="{robot["robot"]}"]')
        assert figure.locator(".estimate-iou").inner_text() == (
            f"Robot {robot['robot']}: IoU {robot['iou']:.3f}"
        )
        canvas = figure.locator("canvas")
        box = canvas.bounding_box()
        assert box is not None and box["width"] > 200 and box["height"] > 100
        # Every query point drawn, in its kind, as the server's truth and answers say.
        drawn = json.loads(canvas.get_attribute("data-points") or "[]")
        truth = {q["index"]: q["reachable"] for q in robot["truth"]["query_points"]}
        selected = set(robot["selected"])
        assert len(drawn) == len(truth) == robot["n_queries"]
        for point in drawn:
            reachable, chosen = truth[point["index"]], point["index"] in selected
            want = {
                (True, True): "hit",
                (True, False): "false_alarm",
                (False, True): "miss",
                (False, False): "rejection",
            }[(chosen, reachable)]
            assert point["kind"] == want, point
            assert 0 <= point["px"] <= box["width"] and 0 <= point["py"] <= box["height"]
        counts = json.loads(canvas.get_attribute("data-counts") or "{}")
        union = counts["hit"] + counts["false_alarm"] + counts["miss"]
        assert robot["iou"] == pytest.approx(counts["hit"] / union if union else 0.0)
        # The canvas is drawn, not blank: more than the table's two colours.
        colours = page.evaluate(
            """(el) => {
                const d = el.getContext('2d').getImageData(0, 0, el.width, el.height).data;
                const seen = new Set();
                for (let i = 0; i < d.length; i += 4 * 97) seen.add(`${d[i]},${d[i+1]},${d[i+2]}`);
                return seen.size;
            }""",
            canvas.element_handle(),
        )
        assert colours > 6
    # Every kind of point drawn somewhere (the bot selects every third point).
    kinds = {
        p["kind"]
        for c in page.locator("#estimate-panels canvas").all()
        for p in json.loads(c.get_attribute("data-points") or "[]")
    }
    assert kinds == {"hit", "false_alarm", "miss", "rejection"}
    legend = page.locator("#estimate-legend li")
    assert legend.count() == 5
    assert "selected & reachable" in legend.nth(0).inner_text()
    assert "correctly unselected" in page.locator("#estimate-legend").inner_text()
    # The replay beside it plays the stored game.
    page.wait_for_selector("#replay[data-ready=true]")
    page.click("#replay-play")
    expect(page.locator("#replay-caption")).to_have_text(re.compile("^round"))
    page.locator("#estimates").screenshot(path=str(ARTIFACTS / "admin-estimates.png"))
    assert page.js_errors == []


def test_the_analysis_page_toggles_between_pooled_and_per_participant(
    live_server: LiveServer,
    page,  # type: ignore[no-untyped-def]
) -> None:
    completed_participant(live_server)
    login(page, live_server)
    page.goto(f"{live_server.base_url}/admin/analysis?mode=debug")
    pooled = admin_get(live_server, "/api/admin/analysis?mode=debug")
    assert page.locator("#analysis-unit").get_attribute("data-unit") == "pooled"
    assert page.locator("#analysis-n").inner_text() == pooled["n"]["label"]
    assert "participant-robot pairs" in pooled["n"]["label"]
    page.click("#unit-participant")
    page.wait_for_selector("#analysis-unit[data-unit=participant]")
    assert "unit=participant" in page.url and "mode=debug" in page.url
    per_person = admin_get(live_server, "/api/admin/analysis?mode=debug&unit=participant")
    assert page.locator("#analysis-n").inner_text() == per_person["n"]["label"]
    assert per_person["n"]["samples"] == per_person["n_participants"]
    header = page.locator("#means-by-condition thead").inner_text()
    for condition in ("belief", "static", "traversal"):
        assert per_person["by_condition"][condition]["n"]["label"] in header
    for name in ("iou", "reward", "likert"):
        assert image_loaded(page, f"figure-{name}"), name
        assert "unit=participant" in (page.locator(f"#figure-{name}").get_attribute("src") or "")
    # Changing the data keeps the unit.
    page.click("form.filters button[type=submit]")
    page.wait_for_selector("#analysis-unit[data-unit=participant]")
    page.click("#unit-pooled")
    page.wait_for_selector("#analysis-unit[data-unit=pooled]")
    assert page.locator("#analysis-n").inner_text() == pooled["n"]["label"]
    assert page.js_errors == []


def test_the_dashboard_fits_a_phone(live_server: LiveServer, browser) -> None:  # type: ignore[no-untyped-def]
    pid = completed_participant(live_server)
    context = browser.new_context(viewport={"width": 390, "height": 844}, is_mobile=True)
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    try:
        login(page, live_server)
        pages = (*ADMIN_PAGES, f"/admin/participants/{pid}", "/admin/analysis?unit=participant")
        for path in pages:
            page.goto(f"{live_server.base_url}{path}")
            page.wait_for_load_state("load")
            # (A phone's browser widens the layout to fit what overflows: innerWidth too.)
            width = page.evaluate("[document.documentElement.scrollWidth, window.innerWidth]")
            assert width[0] <= width[1] == 390, (path, width)
            # What is hidden stays hidden at a phone's width (its tables are display: block).
            shown = page.evaluate(
                "[...document.querySelectorAll('[hidden]')]"
                ".filter((e) => getComputedStyle(e).display !== 'none').map((e) => e.id)"
            )
            assert shown == [], (path, shown)
            for name in NAV:
                link = page.locator(".admin-bar nav a", has_text=name)
                assert link.is_visible(), (path, name)
                box = link.bounding_box()
                assert box is not None and box["x"] >= 0 and box["x"] + box["width"] <= 390, (
                    path,
                    name,
                    box,
                )
            logout = page.locator(".admin-bar .logout button").bounding_box()
            assert logout is not None and logout["x"] + logout["width"] <= 390, path
            page.screenshot(
                path=str(ARTIFACTS / f"admin-phone{path.replace('/', '-')[:40]}.png"),
                full_page=False,
            )
        # Every nav link reachable: a tap opens its page.
        for name, path in zip(NAV, ADMIN_PAGES, strict=True):
            page.locator(".admin-bar nav a", has_text=name).click()
            page.wait_for_url(f"{live_server.base_url}{path}")
            current = page.locator(".admin-bar nav a[aria-current=page]").inner_text()
            assert current == name
        assert errors == []
    finally:
        context.close()


LIVE_CONFIG = Path(__file__).resolve().parents[1] / "support" / "adaptive-config.json"


def test_an_adaptive_participants_page_shows_and_plays_its_planned_demos(
    start_live_server: Callable[..., LiveServer],
    tmp_path: Path,
    page,  # type: ignore[no-untyped-def]
) -> None:
    from app.services.analysis.pilot import run_http_pilot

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
    # One simulated adaptive participant, through the pilot (mode debug).
    result = run_http_pilot(server.base_url, 1, seed=2)
    assert result["completed"] == 1, result["errors"]
    listed = admin_get(server, "/api/admin/participants?mode=debug")
    (item,) = listed["items"]
    pid = item["id"]
    detail = admin_get(server, f"/api/admin/participants/{pid}")
    assert detail["participant"]["condition"] == "adaptive"
    assert detail["participant"]["step_total"] == 33  # 1 + (2 x 4 + 2) x 3 + 2
    for robot in detail["robots"]:
        planned = robot["planned_demos"]
        assert [d["demo_index"] for d in planned] == [1, 2, 3]
        assert [d["probe"]["probe"] for d in planned] == [1, 2, 3]
        for d in planned:
            assert d["status"] in ("planned", "fallback") and d["demo"]["frames"]
            assert d["fallback"] == (d["status"] == "fallback")
            assert not d["fallback"] or d["reason"]
            # The replay draws what the participant was served.
            assert robot["game"]["demos"][d["demo_index"]] == d["demo"]
    with_plans = [r for r in detail["robots"] if r["robot"] in ("A", "B")]
    assert any(d["status"] == "planned" for r in with_plans for d in r["planned_demos"])

    login(page, server)
    page.goto(f"{server.base_url}/admin/participants/{pid}")
    # The step reached over the participant's own last step (done).
    assert page.locator("#step").inner_text() == "32 / 32"
    page.wait_for_selector("#planned[data-ready=true]")
    figures = page.locator("#planned figure.planned-demo")
    assert figures.count() == 9
    for robot in detail["robots"]:
        for d in robot["planned_demos"]:
            figure = page.locator(
                f'#planned figure[data-robot="{robot["robot"]}"][data-demo="{d["demo_index"]}"]'
            )
            assert figure.get_attribute("data-status") == d["status"]
            belief = figure.locator(".planned-belief").inner_text()
            fallback = figure.locator(".planned-fallback").inner_text()
            if d["belief"] and d["belief"].get("fitted"):
                gamma = d["belief"]["parameters"]["gamma"]
                assert f"γ = {gamma:.4g}" in belief, belief
            if d["fallback"]:
                assert fallback == f"yes: {d['reason']}"
            else:
                assert fallback == "no"
                assert d["solver_status"] in figure.locator(".planned-solver").inner_text()
            probe = figure.locator(".planned-probe").inner_text()
            assert probe.startswith(f"probe {d['demo_index']}: {len(d['probe']['selected'])} of")
            # The probe's answers drawn over every query point.
            drawn = json.loads(figure.locator("canvas").get_attribute("data-points") or "[]")
            assert len(drawn) == robot["n_queries"]
            assert {p["index"] for p in drawn if p["selected"]} == set(d["probe"]["selected"])
    # Play a planned one: the study's player animates it to its end.
    robot, d = next(
        (r, d) for r in with_plans for d in r["planned_demos"] if d["status"] == "planned"
    )
    figure = page.locator(
        f'#planned figure[data-robot="{robot["robot"]}"][data-demo="{d["demo_index"]}"]'
    )
    canvas = figure.locator("canvas")
    box = canvas.bounding_box()
    assert box is not None and box["width"] > 200 and box["height"] > 100
    snapshot = "(el) => el.toDataURL()"
    before = canvas.evaluate(snapshot)
    figure.locator(".planned-play").click()
    page.wait_for_timeout(300)
    assert figure.get_attribute("data-playing") == "true"
    assert canvas.evaluate(snapshot) != before  # a frame mid-way, not the final pose
    page.wait_for_selector(
        f'#planned figure[data-robot="{robot["robot"]}"][data-demo="{d["demo_index"]}"]'
        "[data-played=true]",
        timeout=(d["demo"]["duration_s"] + 10) * 1000,
    )
    assert figure.locator(".planned-state").inner_text().startswith("played")
    page.locator("#planned").screenshot(path=str(ARTIFACTS / "admin-planned.png"))

    # The study's one condition on the other pages: the stimulus viewer says what it draws
    # for it, the analysis compares nothing and draws its bars.
    page.goto(f"{server.base_url}/admin/stimuli")
    page.wait_for_selector("#stimuli[data-ready=true]")
    options = page.locator("#stim-condition option").all_inner_texts()
    assert options == ["adaptive"]
    expect(page.locator("#stim-note")).to_be_visible()
    assert page.locator("#stim-note").inner_text().startswith("Planned live")
    assert page.locator("#stim-panels figure").count() == 4  # belief's four demonstrations
    expect(page.locator("#stim-pool")).to_be_hidden()  # no traversal pool in this study
    assert page.js_errors == []
    # (The analysis page's human-model panel asks for its own fit, not checked here.)
    page.goto(f"{server.base_url}/admin/analysis?mode=debug")
    header = page.locator("#means-by-condition thead").inner_text()
    assert "adaptive" in header and "belief" not in header
    for name in ("iou", "reward", "likert"):
        assert image_loaded(page, f"figure-{name}"), name
