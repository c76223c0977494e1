"""The stimuli page in headless Chromium: every demo set a participant can see (belief,
static, each traversal draw) with its simulated figures, and each draw's demonstrations
played on choosing it."""

from __future__ import annotations

import httpx
import pytest

from tests.conftest import ARTIFACTS
from tests.e2e.test_admin_dashboard import login, secrets
from tests.support.server import LiveServer

pytestmark = pytest.mark.browser


def test_the_stimuli_page_shows_each_demo_sets_figures_and_plays_a_draw(
    live_server: LiveServer, page
) -> None:  # type: ignore[no-untyped-def]
    token = secrets(live_server)["admin_token"]
    data = httpx.get(
        f"{live_server.base_url}/api/admin/stimuli",
        headers={"Authorization": f"Bearer {token}"},
        timeout=60,
    ).json()
    login(page, live_server)
    page.goto(f"{live_server.base_url}/admin/stimuli")
    page.wait_for_selector("#stimuli[data-ready=true]")
    robot = page.locator("#stim-robot").input_value()
    figures = data["robots"][robot]["figures"]
    rows = page.locator("#stim-figures tbody tr")
    assert rows.count() == len(figures) >= 2 + 5
    for k, f in enumerate(figures):
        row = rows.nth(k)
        assert row.locator("td.condition").inner_text() == f["condition"]
        assert float(row.locator("td.iou").inner_text()) == pytest.approx(f["iou"], abs=5e-4)
        assert float(row.locator("td.reward").inner_text()) == pytest.approx(f["reward"], abs=5e-4)
        if f["draw"] is not None:
            assert row.locator("td.seed").inner_text() == str(f["seed"])
            for m in ("iou", "iou_queries", "reward"):
                shown = float(row.locator(f"td.percentile_{m}").inner_text())
                assert shown == pytest.approx(f[f"percentile_{m}"], abs=0.05)
    pool = page.locator("#stim-pool").inner_text()
    assert "reference seeds" in pool and "expected reward" in pool

    # the draw chooser appears for traversal only, and a draw plays its own demonstrations
    assert page.locator("#stim-draw-label").is_hidden()
    page.select_option("#stim-condition", "traversal")
    assert page.locator("#stim-draw-label").is_visible()
    draws = data["robots"][robot]["conditions"]["traversal"]["draws"]
    assert page.locator("#stim-draw option").count() == len(draws)
    page.select_option("#stim-draw", "3")
    captions = page.locator("#stim-panels figcaption")
    assert captions.count() == len(draws[3]["demos"])
    last = captions.nth(captions.count() - 1).inner_text()
    assert f"{draws[3]['grid_iou_after'][-1]:.2f}" in last
    page.click("#stim-play")
    page.wait_for_function("document.getElementById('stim-caption').textContent.startsWith('demo')")
    page.screenshot(path=str(ARTIFACTS / "admin-stimuli-draws.png"), full_page=True)
    assert page.js_errors == []
