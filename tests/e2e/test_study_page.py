"""The study page in headless Chromium, as a participant's browser shows it."""

from __future__ import annotations

from tests.support.server import LiveServer


def test_study_page_renders_styled_without_errors(live_server: LiveServer, page) -> None:  # type: ignore[no-untyped-def]
    response = page.goto(f"{live_server.base_url}/study")
    assert response is not None and response.status == 200
    heading = page.locator("h1")
    assert heading.inner_text() == "Working with robots"
    # The stylesheet is served by the app itself and applied.
    background = page.evaluate("getComputedStyle(document.querySelector('.page')).backgroundColor")
    assert background == "rgb(255, 255, 255)"
    assert page.js_errors == []
