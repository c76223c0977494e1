"""``python -m app serve`` as a researcher runs it: migrates, prints the links, answers."""

from __future__ import annotations

import httpx

from tests.support.server import LiveServer


def test_serve_prints_links_and_answers(live_server: LiveServer) -> None:
    log = live_server.log()
    assert f"participant link: {live_server.base_url}/study" in log
    assert f"admin dashboard:  {live_server.base_url}/admin" in log
    if "CALIB_DATABASE_URL" not in live_server.env:
        assert (live_server.var_dir / "calib.sqlite3").exists()
    assert (live_server.var_dir / "secrets.json").exists()

    health = httpx.get(f"{live_server.base_url}/healthz")
    assert health.status_code == 200
    study = httpx.get(f"{live_server.base_url}/study")
    assert study.status_code == 200
    csp = study.headers["content-security-policy"]
    assert "script-src 'self'" in csp and "frame-ancestors 'self' https://www.mturk.com" in csp
    css = httpx.get(f"{live_server.base_url}/static/css/study.css")
    assert css.status_code == 200 and "text/css" in css.headers["content-type"]
