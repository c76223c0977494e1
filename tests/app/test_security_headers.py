"""The server's edges: security headers on every response (errors and unhandled exceptions
included), ``Cache-Control: no-store`` on the researcher's side, bounded paging."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.responses import StreamingResponse
from fastapi.testclient import TestClient
from httpx import Response

from app.main import create_app
from tests.app.admin_factory import (
    AUTH,
    add_participant,
    session_for,
    settings_for,
    store_bundle,
)
from tests.app.test_admin_auth import log_in

HUGE = "4611686018427387904"  # 2**62: an SQLite or PostgreSQL offset of it overflows


def assert_security_headers(response: Response, framable: bool = False) -> None:
    csp = response.headers["content-security-policy"]
    assert "default-src 'self'" in csp and "script-src 'self'" in csp
    assert response.headers["x-content-type-options"] == "nosniff"
    assert response.headers["referrer-policy"] == "same-origin"
    if framable:
        assert "x-frame-options" not in response.headers
        assert "frame-ancestors 'self' https://worker.mturk.com" in csp
    else:
        assert response.headers["x-frame-options"] == "DENY"
        assert "frame-ancestors 'none'" in csp


def app_that_fails(settings: Any) -> FastAPI:
    """The real application, plus routes that raise."""
    app = create_app(settings)

    async def boom() -> None:
        raise RuntimeError("the database went away")

    def streamed_then_boom() -> StreamingResponse:
        def body() -> Iterator[bytes]:
            yield b"participant_id\n"
            raise RuntimeError("lost half-way")

        return StreamingResponse(body(), media_type="text/csv")

    for path in ("/api/boom", "/admin/boom", "/api/admin/boom", "/study/boom"):
        app.add_api_route(path, boom)
    app.add_api_route("/api/half", streamed_then_boom)
    return app


@pytest.fixture
def settings(tmp_path: Path) -> Any:
    return settings_for(f"sqlite:///{tmp_path / 'db.sqlite3'}", tmp_path)


def test_an_unhandled_exception_is_a_json_500_with_the_headers(
    settings: Any, caplog: pytest.LogCaptureFixture
) -> None:
    with TestClient(app_that_fails(settings)) as client:
        with caplog.at_level(logging.ERROR):
            response = client.get("/api/boom?workerId=A1SECRET")
        assert response.status_code == 500
        assert response.json() == {"detail": "Internal server error"}
        assert response.headers["content-type"] == "application/json"
        assert_security_headers(response)
        assert "the database went away" not in response.text
        logged = [r for r in caplog.records if r.exc_info and "/api/boom" in r.getMessage()]
        assert len(logged) == 1
        assert isinstance(logged[0].exc_info[1], RuntimeError)  # type: ignore[index]
        assert "A1SECRET" not in caplog.text  # the query (worker IDs) stays out of the log
        for path in ("/admin/boom", "/api/admin/boom"):
            admin = client.get(path)
            assert admin.status_code == 500
            assert_security_headers(admin)
            assert admin.headers["cache-control"] == "no-store"
        framed = client.get("/study/boom")
        assert framed.status_code == 500
        assert_security_headers(framed, framable=True)
        # Once part of the answer is out there is nothing to replace it with: the error
        # reaches the server, which drops the connection.
        with pytest.raises(RuntimeError, match="lost half-way"):
            client.get("/api/half")


def test_errors_carry_the_headers(settings: Any) -> None:
    with TestClient(create_app(settings)) as client:
        cases = [
            client.get("/no-such-page"),
            client.delete("/healthz"),
            client.post("/api/sessions", content=b"{", headers={"Content-Type": "text/json"}),
            client.post("/api/sessions", content=b"x" * 70_000),
            client.get("/api/admin/overview"),
            client.get("/api/admin/participants?per_page=0", headers=AUTH),
        ]
        assert [r.status_code for r in cases] == [404, 405, 422, 413, 401, 422]
        for response in cases:
            assert_security_headers(response)


def test_the_researcher_side_is_never_cached(settings: Any) -> None:
    session = session_for(settings)
    stimulus_set = store_bundle(session)
    p = add_participant(session, stimulus_set, worker_id="A1WORKER")
    session.close()
    with TestClient(create_app(settings)) as client:
        anonymous = [
            client.get("/admin/login"),
            client.get("/admin", follow_redirects=False),
            client.get("/api/admin/overview"),
        ]
        api = [
            client.get(path, headers=AUTH)
            for path in (
                "/api/admin/overview",
                "/api/admin/participants",
                f"/api/admin/participants/{p.public_id}",
                "/api/admin/export?table=participants&identify=true",
                "/api/admin/export?table=participants&format=json&identify=true",
                "/api/admin/export/archive?identify=true",
                "/api/admin/export/dictionary",
                "/api/admin/analysis/figures/iou.svg",
            )
        ]
        assert "A1WORKER" in api[3].text
        log_in(client)
        pages = [
            client.get(path)
            for path in (
                "/admin",
                "/admin/participants",
                f"/admin/participants/{p.public_id}",
                "/admin/analysis",
                "/admin/stimuli",
                "/admin/power",
                "/admin/hits",
                "/admin/exports",
            )
        ]
        for response in anonymous + api + pages:
            assert response.status_code in (200, 303, 401), response.url
            assert response.headers["cache-control"] == "no-store", response.url
            assert_security_headers(response)
        assert all(r.status_code == 200 for r in api + pages)
        # The participant's side and the static files keep their own caching.
        assert "cache-control" not in client.get("/healthz").headers
        assert client.get("/static/css/admin.css").headers.get("cache-control") != "no-store"


def test_paging_is_bounded(database_url: str, tmp_path: Path) -> None:
    settings = settings_for(database_url, tmp_path)
    session = session_for(settings)
    stimulus_set = store_bundle(session)
    for k in range(3):
        add_participant(session, stimulus_set, worker_id=f"WPAGE{k}")
    session.close()
    with TestClient(create_app(settings)) as client:
        for name in ("page", "per_page"):
            for value in (HUGE, "-" + HUGE, "0"):
                refused = client.get(f"/api/admin/participants?{name}={value}", headers=AUTH)
                assert refused.status_code == 422, (name, value)
                assert refused.json()["detail"][0]["loc"] == ["query", name]
        log_in(client)
        # The dashboard's page clamps what a researcher edits into its URL.
        far = client.get(f"/admin/participants?page={HUGE}")
        assert far.status_code == 200
        assert "3 participants; page 1000000 of 1." in far.text
        low = client.get(f"/admin/participants?page=-{HUGE}&per_page={HUGE}")
        assert low.status_code == 200 and "page 1 of 1." in low.text
        assert low.text.count("WPAGE") == 3
        assert client.get("/admin/participants?page=abc").status_code == 422


def test_framing_is_allowed_on_the_study_pages_only_on_the_paths_boundary(settings: Any) -> None:
    with TestClient(create_app(settings)) as client:
        assert_security_headers(client.get("/study"), framable=True)
        assert_security_headers(client.get("/study/anything"), framable=True)
        for path in ("/studyXYZ", "/study-admin", "/studyx/y"):
            response = client.get(path)
            assert response.status_code == 404
            assert_security_headers(response)  # DENY, frame-ancestors 'none'


def test_strict_transport_security_only_over_https(settings: Any) -> None:
    with TestClient(create_app(settings), base_url="https://testserver") as client:
        for path in ("/study", "/healthz", "/admin/login", "/no-such-page"):
            hsts = client.get(path).headers.get("strict-transport-security")
            assert hsts == "max-age=31536000; includeSubDomains", path
    with TestClient(create_app(settings)) as client:  # plain HTTP
        assert "strict-transport-security" not in client.get("/study").headers


@pytest.mark.live
def test_hsts_through_a_trusted_proxy_and_not_from_anyone_else(start_live_server: Any) -> None:
    """uvicorn takes X-Forwarded-Proto from the trusted proxies alone: a forged header from
    another address gets no HSTS (it would pin a site that may not serve HTTPS)."""
    import httpx

    https = {"X-Forwarded-Proto": "https", "X-Forwarded-For": "203.0.113.9"}
    trusted = start_live_server(env={"CALIB_TRUSTED_PROXIES": "127.0.0.1/32"})
    got = httpx.get(f"{trusted.base_url}/study", headers=https)
    assert got.headers["strict-transport-security"].startswith("max-age=31536000")
    assert "strict-transport-security" not in httpx.get(f"{trusted.base_url}/study").headers
    untrusted = start_live_server(env={"CALIB_TRUSTED_PROXIES": "192.0.2.0/24"})
    forged = httpx.get(f"{untrusted.base_url}/study", headers=https)
    assert forged.status_code == 200
    assert "strict-transport-security" not in forged.headers
