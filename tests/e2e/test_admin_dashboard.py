"""The researchers' dashboard in headless Chromium: login, overview, a pilot run from the
button, a participant's page (scores, replay, exclusion), the analysis charts, the stimuli."""

from __future__ import annotations

import json
import re
import time

import httpx
import pytest
from playwright.sync_api import expect

from tests.conftest import ARTIFACTS
from tests.support.server import LiveServer

pytestmark = pytest.mark.browser


def secrets(live_server: LiveServer) -> dict[str, str]:
    data: dict[str, str] = json.loads((live_server.var_dir / "secrets.json").read_text())
    return data


def login(page, live_server: LiveServer) -> None:  # type: ignore[no-untyped-def]
    page.goto(f"{live_server.base_url}/admin")
    assert "/admin/login" in page.url
    page.fill("input[name=password]", secrets(live_server)["admin_password"])
    page.click("button[type=submit]")
    page.wait_for_url(f"{live_server.base_url}/admin")


def image_loaded(page, element_id: str, timeout: float = 20.0) -> bool:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if page.evaluate(
            "(id) => { const img = document.getElementById(id);"
            " return img.complete && img.naturalWidth > 0; }",
            element_id,
        ):
            return True
        time.sleep(0.2)
    return False


def wait_for_pilot(live_server: LiveServer, token: str, timeout: float = 240.0) -> dict:  # type: ignore[type-arg]
    deadline = time.monotonic() + timeout
    headers = {"Authorization": f"Bearer {token}"}
    while time.monotonic() < deadline:
        state = httpx.get(f"{live_server.base_url}/api/admin/pilot", headers=headers).json()
        if not state.get("running"):
            return state  # type: ignore[no-any-return]
        time.sleep(0.5)
    raise AssertionError("the pilot did not finish")


def test_login_rejects_a_wrong_password_then_logs_in_and_out(live_server: LiveServer, page) -> None:  # type: ignore[no-untyped-def]
    page.goto(f"{live_server.base_url}/admin/participants")
    assert "/admin/login" in page.url
    page.fill("input[name=password]", "not-the-password")
    page.click("button[type=submit]")
    assert page.locator(".error").inner_text() == "Wrong password."
    page.fill("input[name=password]", secrets(live_server)["admin_password"])
    page.click("button[type=submit]")
    page.wait_for_url(f"{live_server.base_url}/admin/participants")
    cookie = next(c for c in page.context.cookies() if c["name"] == "calib_admin")
    assert cookie["httpOnly"] and cookie["sameSite"] == "Lax"
    page.click("text=Log out")
    page.wait_for_url(f"{live_server.base_url}/admin/login")
    page.goto(f"{live_server.base_url}/admin")
    assert "/admin/login" in page.url
    # The wrong password's page is a 401, which Chromium logs; nothing else may fail.
    assert [e for e in page.js_errors if "401" not in e] == []


def test_pilot_participant_and_analysis_pages(live_server: LiveServer, page) -> None:  # type: ignore[no-untyped-def]
    token = secrets(live_server)["admin_token"]
    login(page, live_server)
    assert page.locator("#status-table tbody tr").count() == 3
    assert page.locator("#recruitment-state").inner_text() in ("open", "closed")
    page.screenshot(path=str(ARTIFACTS / "admin-overview.png"), full_page=True)

    page.fill("input[name=n]", "6")
    page.click("#run-pilot")
    page.wait_for_url(f"{live_server.base_url}/admin")
    state = wait_for_pilot(live_server, token)
    assert state["last"]["completed"] == 6, state
    page.reload()
    assert "Last run: 6 of 6 completed" in page.locator("#pilot-status").inner_text()

    page.goto(f"{live_server.base_url}/admin/participants?mode=debug")
    rows = page.locator("#participants-table tbody tr")
    assert rows.count() >= 6
    rows.first.locator("a").click()
    page.wait_for_selector("#replay[data-ready=true]")
    assert page.locator("#robot-scores tbody tr").count() == 3
    iou_cells = page.locator("#robot-scores td.iou").all_inner_texts()
    assert all(0.0 <= float(v) <= 1.0 for v in iou_cells)
    assert page.locator("#timeline tbody tr").count() > 10
    page.click("#replay-play")
    expect(page.locator("#replay-caption")).to_have_text(re.compile("^round"))
    page.screenshot(path=str(ARTIFACTS / "admin-participant.png"), full_page=True)
    page.fill("#exclusion-form input[name=reason]", "pilot: checking the exclusion flow")
    page.click("#exclusion-form button")
    page.wait_for_selector("#exclusion-history li")
    assert "checking the exclusion flow" in page.locator("#exclusion-history").inner_text()
    assert "excluded" in page.locator("#status").inner_text()

    page.goto(f"{live_server.base_url}/admin/analysis?mode=debug")
    expected = httpx.get(
        f"{live_server.base_url}/api/admin/analysis?mode=debug",
        headers={"Authorization": f"Bearer {token}"},
    ).json()
    assert expected["n_participants"] >= 5  # the 6 of the pilot, one excluded
    summary = page.locator("#analysis-summary").inner_text()
    assert summary.startswith(
        f"{expected['n_participants']} participants, {expected['n_observations']} observations"
    )
    for name in ("iou", "reward", "likert"):
        assert image_loaded(page, f"figure-{name}"), name
    assert page.locator("#apa-sentences li").count() >= 6
    assert page.locator("#tests-all tbody tr").count() == 6
    # The human-model panel: the endpoint's fit beside the planner's values.
    page.wait_for_selector("#human-model[data-state=ready]", timeout=60_000)
    fitted = httpx.get(
        f"{live_server.base_url}/api/admin/human-model?mode=debug",
        headers={"Authorization": f"Bearer {token}"},
    ).json()
    assert page.locator("#human-model-table tbody tr").count() == len(fitted["parameters"]) == 5
    status = page.locator("#human-model-status").inner_text()
    assert status.startswith(f"{fitted['n_participants']} participants, {fitted['n_points']}")
    gamma = page.locator("#human-model-table tr[data-parameter=gamma]")
    assert float(gamma.locator("td.estimate").inner_text()) == pytest.approx(
        fitted["parameters"]["gamma"]["estimate"], rel=1e-3
    )
    assert float(gamma.locator("td.planner").inner_text()) == fitted["planner_config"]["gamma"]
    assert (
        page.locator("#human-model-table tr[data-parameter=lapse] td.planner").inner_text() == "–"
    )
    assert page.locator("#human-model-table tr[data-parameter=tau] td.planner").inner_text() == "0"
    page.select_option("#human-model-filters select[name=robot]", "A")
    page.wait_for_selector("#human-model[data-state=ready]")
    assert "robot=A" in (page.locator("#human-model-json").get_attribute("href") or "")
    page.goto(f"{live_server.base_url}/admin/analysis")  # live: no data, said so
    page.wait_for_selector("#human-model[data-state=empty]")
    assert "no reachability estimates" in page.locator("#human-model-status").inner_text()
    page.goto(f"{live_server.base_url}/admin/analysis?mode=debug")
    page.wait_for_selector("#human-model[data-state=ready]", timeout=60_000)
    page.screenshot(path=str(ARTIFACTS / "admin-analysis.png"), full_page=True)
    png = page.request.get(f"{live_server.base_url}/api/admin/analysis/figures/iou.png?mode=debug")
    assert png.ok and png.body().startswith(b"\x89PNG")

    page.goto(f"{live_server.base_url}/admin/stimuli")
    page.wait_for_selector("#stimuli[data-ready=true]")
    assert page.locator("#stim-panels canvas").count() == 4
    page.click("#stim-play")
    page.wait_for_function("document.getElementById('stim-caption').textContent.startsWith('demo')")
    page.screenshot(path=str(ARTIFACTS / "admin-stimuli.png"), full_page=True)

    page.goto(f"{live_server.base_url}/admin/power?n=6&runs=2")
    assert page.locator("#power-table tbody tr").count() == 6 * 4 + 3
    page.goto(f"{live_server.base_url}/admin/exports")
    archive = page.request.get(f"{live_server.base_url}/api/admin/export/archive?mode=debug")
    assert archive.ok and archive.body()[:2] == b"PK"
    assert page.js_errors == []
