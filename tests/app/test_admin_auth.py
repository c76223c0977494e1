"""Dashboard login: CSRF on the form, constant-time password, signed expiring session,
logout, the throttle on wrong passwords, and no open redirect."""

from __future__ import annotations

import re
from pathlib import Path

from fastapi.testclient import TestClient

from app.main import create_app
from app.services import auth
from tests.app.admin_factory import STRONG, settings_for


def login_token(client: TestClient, path: str = "/admin/login") -> str:
    page = client.get(path)
    match = re.search(r'name="csrf" value="([^"]+)"', page.text)
    assert match
    return match.group(1)


def test_login_csrf_session_and_logout(tmp_path: Path) -> None:
    settings = settings_for(f"sqlite:///{tmp_path / 'db.sqlite3'}", tmp_path)
    with TestClient(create_app(settings)) as client:
        token = login_token(client)
        no_csrf = client.post(
            "/admin/login", data={"password": STRONG["admin_password"]}, follow_redirects=False
        )
        assert no_csrf.status_code == 403
        token = login_token(client)
        out = client.post(
            "/admin/login",
            data={"password": STRONG["admin_password"], "csrf": token, "next": "//evil.example"},
            follow_redirects=False,
        )
        assert out.status_code == 303 and out.headers["location"] == "/admin"
        cookie = out.headers["set-cookie"]
        assert "HttpOnly" in cookie and "SameSite=lax" in cookie and "Secure" not in cookie
        page = client.get("/admin")
        assert page.status_code == 200
        csrf = page.text.split('data-csrf="')[1].split('"')[0]
        # Forms refuse a missing or foreign CSRF token.
        bad = client.post("/admin/recruitment", data={"csrf": "x", "open": "on"})
        assert bad.status_code == 403
        assert client.post("/admin/logout", data={"csrf": "nope"}).status_code == 403
        gone = client.post("/admin/logout", data={"csrf": csrf}, follow_redirects=False)
        assert gone.status_code == 303
        assert client.get("/admin", follow_redirects=False).status_code == 303


def test_forged_or_expired_sessions_are_refused() -> None:
    key = STRONG["secret_key"]
    session, cookie = auth.new_session(key)
    assert auth.read_session(key, cookie) == session
    assert auth.read_session("another-key-" + "x" * 30, cookie) is None
    assert auth.read_session(key, cookie[:-2] + "xx") is None
    assert auth.read_session(key, cookie, max_age_s=-1) is None
    assert auth.read_session(key, None) is None
    assert auth.bearer_token("Bearer abc") == "abc"
    assert auth.bearer_token("Basic abc") is None
    assert not auth.same_secret("", "")


def test_wrong_passwords_are_throttled(tmp_path: Path) -> None:
    settings = settings_for(f"sqlite:///{tmp_path / 'db.sqlite3'}", tmp_path)
    throttle = auth.LoginThrottle(max_failures=3, window_s=60)
    assert throttle.retry_after("a", now=0) is None
    for t in range(3):
        throttle.failed("a", now=t)
    assert throttle.retry_after("a", now=5) == 60 - 5
    assert throttle.retry_after("b", now=5) is None
    assert throttle.retry_after("a", now=61) is None
    auth.LOGIN_THROTTLE.succeeded("testclient")
    with TestClient(create_app(settings)) as client:
        for _ in range(auth.LOGIN_THROTTLE.max_failures):
            token = login_token(client)
            wrong = client.post("/admin/login", data={"password": "guess", "csrf": token})
            assert wrong.status_code == 401
        token = login_token(client)
        blocked = client.post(
            "/admin/login", data={"password": STRONG["admin_password"], "csrf": token}
        )
        assert blocked.status_code == 429 and "Retry-After" in blocked.headers
    auth.LOGIN_THROTTLE.succeeded("testclient")
