"""Signed debug links from the dashboard: ``POST /api/admin/debug-links`` (admin
credentials, hours in (0, 168]) and the overview's form, in headless Chromium."""

from __future__ import annotations

import json
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlsplit

import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.services.participant.debug_links import debug_token_condition, debug_token_expiry
from tests.app.admin_factory import AUTH, STRONG, session_for, settings_for, store_bundle
from tests.app.test_admin_auth import log_in
from tests.support.server import LiveServer


def token_of(url: str) -> str:
    parts = urlsplit(url)
    assert parts.path == "/study" and not parts.netloc, url
    (token,) = parse_qs(parts.query)["debug"]
    return token


def test_a_researcher_makes_a_debug_link(database_url: str, tmp_path: Path) -> None:
    settings = settings_for(database_url, tmp_path)
    with session_for(settings) as session:
        store_bundle(session)
    with TestClient(create_app(settings)) as client:
        before = datetime.now(UTC)
        made = client.post("/api/admin/debug-links", json={"hours": 24}, headers=AUTH)
        assert made.status_code == 200, made.text
        body = made.json()
        assert set(body) == {"url", "expires_at"}
        token = token_of(body["url"])
        expires_at = datetime.fromisoformat(body["expires_at"])
        assert expires_at.tzinfo is not None
        assert before + timedelta(hours=24) - timedelta(seconds=2) <= expires_at
        assert expires_at <= datetime.now(UTC) + timedelta(hours=24, seconds=1)
        expiry = debug_token_expiry(STRONG["secret_key"], token)
        assert expiry == int(expires_at.timestamp())
        assert debug_token_expiry("another-secret-key-" + "y" * 20, token) is None
        longest = client.post("/api/admin/debug-links", json={"hours": 168}, headers=AUTH)
        assert longest.status_code == 200
        short = client.post("/api/admin/debug-links", json={"hours": 0.5}, headers=AUTH)
        assert short.status_code == 200
        assert client.get(short.json()["url"]).status_code == 200

        # Without credentials nothing; with the dashboard's session, only with its CSRF header.
        assert client.post("/api/admin/debug-links", json={"hours": 1}).status_code == 401
        log_in(client)
        assert client.post("/api/admin/debug-links", json={"hours": 1}).status_code == 403
        csrf = client.get("/admin").text.split('data-csrf="')[1].split('"')[0]
        by_session = client.post(
            "/api/admin/debug-links", json={"hours": 1}, headers={"X-CSRF-Token": csrf}
        )
        assert by_session.status_code == 200
        assert debug_token_expiry(STRONG["secret_key"], token_of(by_session.json()["url"]))


@pytest.mark.parametrize(
    "body",
    [
        {"hours": 0},
        {"hours": -1},
        {"hours": 168.01},
        {"hours": 1e308},
        {"hours": "24"},
        {"hours": True},
        {"hours": None},
        {},
        [],
    ],
)
def test_a_debug_link_needs_hours_between_0_and_168(tmp_path: Path, body: Any) -> None:
    settings = settings_for(f"sqlite:///{tmp_path / 'db.sqlite3'}", tmp_path)
    with TestClient(create_app(settings)) as client:
        refused = client.post("/api/admin/debug-links", json=body, headers=AUTH)
    assert refused.status_code == 422, refused.text
    errors = refused.json()["detail"]
    assert errors[0]["loc"][:2] in (["body", "hours"], ["body"])
    if isinstance(body, dict):
        assert errors[0]["loc"] == ["body", "hours"]


def test_a_debug_link_refuses_a_non_finite_number(tmp_path: Path) -> None:
    settings = settings_for(f"sqlite:///{tmp_path / 'db.sqlite3'}", tmp_path)
    with TestClient(create_app(settings)) as client:
        for literal in (b'{"hours": NaN}', b'{"hours": Infinity}'):
            refused = client.post(
                "/api/admin/debug-links",
                content=literal,
                headers={**AUTH, "Content-Type": "application/json"},
            )
            assert refused.status_code == 422, (literal, refused.text)


def test_the_overview_form_shows_a_link(tmp_path: Path) -> None:
    settings = settings_for(f"sqlite:///{tmp_path / 'db.sqlite3'}", tmp_path)
    with session_for(settings) as session:
        store_bundle(session)
    with TestClient(create_app(settings)) as client:
        log_in(client)
        page = client.get("/admin").text
    assert 'id="debug-link-form"' in page and 'name="hours"' in page
    assert 'src="/static/js/admin-debug-link.js"' in page


def log_in_page(server: LiveServer, page: Any) -> dict[str, str]:
    """The dashboard's log-in, in the browser; returns the server's generated secrets."""
    secrets: dict[str, str] = json.loads((server.var_dir / "secrets.json").read_text())
    page.goto(f"{server.base_url}/admin")
    page.fill("input[name=password]", secrets["admin_password"])
    page.click("button[type=submit]")
    page.wait_for_url(f"{server.base_url}/admin")
    return secrets


@pytest.mark.browser
def test_the_overview_form_makes_a_link_in_the_browser(live_server: LiveServer, page) -> None:  # type: ignore[no-untyped-def]
    secrets = log_in_page(live_server, page)
    page.fill("#debug-link-form input[name=hours]", "2")
    page.click("#make-debug-link")
    page.wait_for_selector("#debug-link-result:not([hidden])")
    url = page.locator("#debug-link-url").inner_text()
    assert url.startswith(f"{live_server.base_url}/study?debug=")
    assert page.locator("#debug-link-url").get_attribute("href") == url
    expires_at = datetime.fromisoformat(
        page.locator("#debug-link-expiry").get_attribute("data-expires-at") or ""
    )
    assert timedelta(hours=1, minutes=59) < expires_at - datetime.now(UTC) <= timedelta(hours=2)
    (token,) = parse_qs(urlsplit(url).query)["debug"]
    assert debug_token_expiry(secrets["secret_key"], token) is not None
    # Out of range: the server's 422 is shown, no link.
    page.fill("#debug-link-form input[name=hours]", "500")
    page.evaluate("document.getElementById('debug-link-form').noValidate = true")
    page.click("#make-debug-link")
    page.wait_for_selector("#debug-link-error:not([hidden])")
    assert "168" in page.locator("#debug-link-error").inner_text()
    assert page.locator("#debug-link-result").is_hidden()
    assert [e for e in page.js_errors if "422" not in e] == []


@pytest.mark.browser
def test_a_preview_link_of_each_condition_lands_in_that_condition(  # type: ignore[no-untyped-def]
    live_server: LiveServer, page
) -> None:
    from tests.e2e.walk import consent, wait_step

    secrets = log_in_page(live_server, page)
    page.fill("#preview-links-form input[name=hours]", "2")
    page.click("#make-preview-links")
    page.wait_for_selector("#preview-links-result:not([hidden])")
    links = page.locator("#preview-links a")
    previews = {
        str(links.nth(i).get_attribute("data-condition")): str(links.nth(i).get_attribute("href"))
        for i in range(links.count())
    }
    assert sorted(previews) == ["belief", "static", "traversal"]
    for condition, url in previews.items():
        assert url.startswith(f"{live_server.base_url}/study?debug=")
        assert debug_token_condition(secrets["secret_key"], token_of_absolute(url)) == condition
    # Each link in a tab of the same browser: each starts its own run, in its condition.
    participants = set()
    for condition, url in previews.items():
        tab = page.context.new_page()
        tab.goto(url)
        assert tab.locator("#preview-badge").get_attribute("data-condition") == condition
        consent(tab)
        wait_step(tab, "instructions")
        session = tab.evaluate(
            """async () => (await fetch('/api/session', {headers: {Authorization:
                 'Bearer ' + Object.values(sessionStorage)[0]}})).json()"""
        )
        assert session["condition"] == condition
        participants.add(session["participant_id"])
        tab.close()
    assert len(participants) == len(previews)
    assert page.js_errors == []


def token_of_absolute(url: str) -> str:
    (token,) = parse_qs(urlsplit(url).query)["debug"]
    return token
