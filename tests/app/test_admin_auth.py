"""Dashboard login: CSRF on the form, constant-time password, signed expiring session
stored on the server (logout ends it), Secure cookies, the throttle on wrong passwords,
and no open redirect."""

from __future__ import annotations

import re
from datetime import UTC, datetime, timedelta
from pathlib import Path

from fastapi import FastAPI
from fastapi.testclient import TestClient
from httpx import Response
from sqlalchemy import Select, select, update

from app.config import Settings
from app.main import create_app
from app.migrate import upgrade
from app.models import AdminSession as AdminSessionRow
from app.services.study import auth
from tests.app.admin_factory import AUTH, STRONG, session_for, settings_for


def aware(value: datetime) -> datetime:
    """SQLite gives back naive UTC times, PostgreSQL aware ones."""
    return value if value.tzinfo else value.replace(tzinfo=UTC)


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
    with TestClient(create_app(settings)) as client:
        for _ in range(client.app.state.runtime.login_throttle.max_failures):
            token = login_token(client)
            wrong = client.post("/admin/login", data={"password": "guess", "csrf": token})
            assert wrong.status_code == 401
        token = login_token(client)
        blocked = client.post(
            "/admin/login", data={"password": STRONG["admin_password"], "csrf": token}
        )
        assert blocked.status_code == 429 and "Retry-After" in blocked.headers
    # Another app (a server started again) has a throttle of its own.
    with TestClient(create_app(settings)) as client:
        token = login_token(client)
        fine = client.post(
            "/admin/login",
            data={"password": STRONG["admin_password"], "csrf": token},
            follow_redirects=False,
        )
        assert fine.status_code == 303


def log_in(client: TestClient) -> str:
    """Log in through the form; returns the session cookie's value."""
    token = login_token(client)
    out = client.post(
        "/admin/login",
        data={"password": STRONG["admin_password"], "csrf": token},
        follow_redirects=False,
    )
    assert out.status_code == 303, out.text
    cookie = client.cookies.get(auth.SESSION_COOKIE)
    assert cookie
    return cookie


def replay(app: FastAPI, cookie: str, path: str) -> Response:
    """``path`` asked for by someone else holding a copy of the cookie."""
    with TestClient(app) as other:
        return other.get(
            path, headers={"Cookie": f"{auth.SESSION_COOKIE}={cookie}"}, follow_redirects=False
        )


def test_logout_ends_the_session_on_the_server(database_url: str, tmp_path: Path) -> None:
    settings = settings_for(database_url, tmp_path)
    app = create_app(settings)
    with TestClient(app) as client:
        before = datetime.now(UTC)
        cookie = log_in(client)
        session = auth.read_session(settings.secret_key, cookie)
        assert session is not None
        with session_for(settings) as db:
            row = db.scalars(stored(session.sid)).one()
            assert row.client == "testclient" and row.ended_at is None
            lifetime = aware(row.expires_at) - aware(row.created_at)
            assert lifetime == timedelta(seconds=auth.SESSION_MAX_AGE_S)
            assert aware(row.created_at) >= before - timedelta(seconds=1)
        assert replay(app, cookie, "/api/admin/overview").status_code == 200
        assert replay(app, cookie, "/admin/participants").status_code == 200
        page = client.get("/admin")
        csrf = page.text.split('data-csrf="')[1].split('"')[0]
        out = client.post("/admin/logout", data={"csrf": csrf}, follow_redirects=False)
        assert out.status_code == 303
        with session_for(settings) as db:
            row = db.scalars(stored(session.sid)).one()
            assert row.ended_at is not None
    # The old cookie, replayed after logout, is refused everywhere.
    api = replay(app, cookie, "/api/admin/overview")
    assert api.status_code == 401 and api.headers["www-authenticate"] == "Bearer"
    for path in ("/admin", "/admin/participants", "/admin/exports"):
        page = replay(app, cookie, path)
        assert page.status_code == 303, path
        assert page.headers["location"].startswith("/admin/login"), path
    with TestClient(app) as other:
        changed = other.post(
            "/api/admin/recruitment",
            json={"open": False},
            headers={"Cookie": f"{auth.SESSION_COOKIE}={cookie}", auth.CSRF_HEADER: session.csrf},
        )
        assert changed.status_code == 401
        # The Bearer token is unchanged.
        assert other.get("/api/admin/overview", headers=AUTH).status_code == 200


def test_only_stored_live_sessions_count(database_url: str, tmp_path: Path) -> None:
    settings = settings_for(database_url, tmp_path)
    app = create_app(settings)
    # Correctly signed, but never stored by a login: refused.
    _unstored, forged = auth.new_session(settings.secret_key)
    assert replay(app, forged, "/api/admin/overview").status_code == 401
    assert replay(app, forged, "/admin").status_code == 303
    with TestClient(app) as client:
        cookie = log_in(client)
    session = auth.read_session(settings.secret_key, cookie)
    assert session is not None
    assert replay(app, cookie, "/api/admin/overview").status_code == 200
    # Expired on the server (the row's expiry passed), though the signature is still young.
    with session_for(settings) as db:
        db.execute(
            update(AdminSessionRow)
            .where(AdminSessionRow.sid == session.sid)
            .values(expires_at=datetime.now(UTC) - timedelta(seconds=1))
        )
        db.commit()
    assert replay(app, cookie, "/api/admin/overview").status_code == 401
    assert replay(app, cookie, "/admin").status_code == 303


def stored(sid: str) -> Select[tuple[AdminSessionRow]]:
    return select(AdminSessionRow).where(AdminSessionRow.sid == sid)


def set_cookie(response: Response, name: str) -> str:
    found = [c for c in response.headers.get_list("set-cookie") if c.startswith(f"{name}=")]
    assert len(found) == 1, response.headers.get_list("set-cookie")
    return found[0]


def test_admin_cookies_are_secure_in_production_even_over_http(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'db.sqlite3'}"
    upgrade(url)
    settings = Settings(env="production", database_url=url, var_dir=tmp_path, **STRONG)
    # TLS ends at the proxy: the server sees plain http.
    with TestClient(create_app(settings), base_url="http://testserver") as client:
        form = client.get("/admin/login")
        login_cookie = set_cookie(form, auth.LOGIN_CSRF_COOKIE)
        assert "Secure" in login_cookie and "HttpOnly" in login_cookie
        token = login_cookie.split(";")[0].split("=", 1)[1]
        # The client keeps a Secure cookie to itself over http: send it by hand.
        out = client.post(
            "/admin/login",
            data={"password": STRONG["admin_password"], "csrf": token},
            headers={"Cookie": f"{auth.LOGIN_CSRF_COOKIE}={token}"},
            follow_redirects=False,
        )
        assert out.status_code == 303, out.text
        session_cookie = set_cookie(out, auth.SESSION_COOKIE)
        assert "Secure" in session_cookie and "HttpOnly" in session_cookie
        assert "Secure" in set_cookie(out, auth.LOGIN_CSRF_COOKIE)
        cookie = session_cookie.split(";")[0].split("=", 1)[1]
        page = client.get("/admin", headers={"Cookie": f"{auth.SESSION_COOKIE}={cookie}"})
        csrf = page.text.split('data-csrf="')[1].split('"')[0]
        gone = client.post(
            "/admin/logout",
            data={"csrf": csrf},
            headers={"Cookie": f"{auth.SESSION_COOKIE}={cookie}"},
            follow_redirects=False,
        )
        assert gone.status_code == 303
        assert "Secure" in set_cookie(gone, auth.SESSION_COOKIE)


def test_admin_cookies_are_secure_over_https_in_development(tmp_path: Path) -> None:
    settings = settings_for(f"sqlite:///{tmp_path / 'db.sqlite3'}", tmp_path)
    with TestClient(create_app(settings), base_url="https://testserver") as client:
        assert "Secure" in set_cookie(client.get("/admin/login"), auth.LOGIN_CSRF_COOKIE)
        token = login_token(client)
        out = client.post(
            "/admin/login",
            data={"password": STRONG["admin_password"], "csrf": token},
            follow_redirects=False,
        )
        assert "Secure" in set_cookie(out, auth.SESSION_COOKIE)
    with TestClient(create_app(settings), base_url="http://testserver") as client:
        assert "Secure" not in set_cookie(client.get("/admin/login"), auth.LOGIN_CSRF_COOKIE)


def test_cycling_addresses_never_unblocks_one() -> None:
    throttle = auth.LoginThrottle(max_failures=3, window_s=900)
    for t in range(3):
        throttle.failed("203.0.113.9", now=t)
    assert throttle.retry_after("203.0.113.9", now=3) is not None
    # An attacker (or a crowd) fails once from each of 10,001 other addresses.
    for k in range(10_001):
        throttle.failed(f"10.{k // 65536}.{k // 256 % 256}.{k % 256}", now=4)
    assert len(throttle) <= throttle.max_clients
    assert throttle.retry_after("203.0.113.9", now=5) is not None
    assert throttle.retry_after("198.51.100.1", now=5) is None


def test_idle_addresses_are_forgotten_first() -> None:
    throttle = auth.LoginThrottle(max_failures=3, window_s=900)
    for k in range(9_999):
        throttle.failed(f"crowd-{k}", now=0)
    throttle.failed("203.0.113.9", now=800)
    throttle.failed("203.0.113.9", now=801)
    # The crowd's failures are out of the window now: those entries go, not the recent two.
    throttle.failed("newcomer-1", now=1000)
    throttle.failed("newcomer-2", now=1000)
    assert len(throttle) == 3
    throttle.failed("203.0.113.9", now=1001)
    assert throttle.retry_after("203.0.113.9", now=1002) is not None
    assert throttle.retry_after("newcomer-1", now=1002) is None


def test_a_blocked_address_stays_blocked_over_http(tmp_path: Path) -> None:
    settings = settings_for(f"sqlite:///{tmp_path / 'db.sqlite3'}", tmp_path)
    attacker, other = ("203.0.113.7", 40000), ("198.51.100.20", 40001)
    with TestClient(create_app(settings), client=attacker) as client:
        throttle = client.app.state.runtime.login_throttle
        for _ in range(throttle.max_failures):
            token = login_token(client)
            wrong = client.post("/admin/login", data={"password": "guess", "csrf": token})
            assert wrong.status_code == 401
        # 10,001 other addresses fail once each (what a botnet's login attempts leave).
        for k in range(10_001):
            throttle.failed(f"192.0.{k // 256}.{k % 256}#{k}")
        token = login_token(client)
        blocked = client.post(
            "/admin/login", data={"password": STRONG["admin_password"], "csrf": token}
        )
        assert blocked.status_code == 429 and int(blocked.headers["Retry-After"]) > 0
        # Another address, on the same app, is let in.
        neighbour = TestClient(client.app, client=other)
        token = login_token(neighbour)
        fine = neighbour.post(
            "/admin/login",
            data={"password": STRONG["admin_password"], "csrf": token},
            follow_redirects=False,
        )
        assert fine.status_code == 303
