"""A client's Host header never reaches a page: asset URLs are root-relative paths."""

from __future__ import annotations

import re
from pathlib import Path

from fastapi.testclient import TestClient

from app.main import create_app
from tests.app.admin_factory import session_for, settings_for, store_bundle
from tests.app.test_admin_auth import log_in

EVIL = {"Host": "evil.example"}


def test_pages_never_reflect_the_host_header(database_url: str, tmp_path: Path) -> None:
    settings = settings_for(database_url, tmp_path)
    with session_for(settings) as session:
        store_bundle(session)
    with TestClient(create_app(settings)) as client:
        study = client.get("/study?workerId=W1&assignmentId=A1&hitId=H1", headers=EVIL)
        login = client.get("/admin/login", headers=EVIL)
        assert study.status_code == 200 and login.status_code == 200
        log_in(client)
        dashboard = [
            client.get(path, headers=EVIL)
            for path in ("/admin", "/admin/participants", "/admin/stimuli", "/admin/exports")
        ]
        for page in [study, login, *dashboard]:
            assert page.status_code == 200, page.url
            assert "evil.example" not in page.text, page.url
            assets = re.findall(r'(?:src|href)="([^"]*/static/[^"]*)"', page.text)
            assert assets, page.url
            assert all(url.startswith("/static/") for url in assets), assets
        # The paths work.
        for url in re.findall(r'(?:src|href)="(/static/[^"]*)"', study.text + login.text):
            assert client.get(url).status_code == 200, url


def test_asset_paths_keep_the_root_path(tmp_path: Path) -> None:
    settings = settings_for(f"sqlite:///{tmp_path / 'db.sqlite3'}", tmp_path)
    with TestClient(create_app(settings), root_path="/calib") as client:
        login = client.get("/admin/login", headers=EVIL)
    assert login.status_code == 200
    assert 'href="/calib/static/css/admin.css"' in login.text
    assert "evil.example" not in login.text
