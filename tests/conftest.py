"""Fixtures shared by every test: databases (SQLite and a real PostgreSQL), the live server,
and headless Chromium through Playwright."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from tests.support.bundle import PlannerFailed, real_bundle, write_synthetic_bundle
from tests.support.postgres import PostgresServer, start_server
from tests.support.requirements import in_ci, unavailable
from tests.support.server import PROJECT_ROOT, LiveServer, ParentPage

# The servers the tests start do not compile REMP's NLP in their solver processes' background
# (a minute and a half of both cores, per fresh var directory); tests/app/test_live_planner.py
# covers that path on its own, and the compiled solves equal the uncompiled to the bit.
os.environ.setdefault("CALIB_ADAPTIVE_COMPILE", "false")

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
ARTIFACTS = PROJECT_ROOT / "test-artifacts"


@pytest.fixture(scope="session")
def postgres_server() -> Iterator[PostgresServer]:
    try:
        server = start_server()
    except LookupError as exc:
        unavailable(str(exc))
    yield server
    server.stop()


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)])
def database_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    """An empty database of each kind; a fresh one for every test."""
    if request.param == "sqlite":
        yield f"sqlite:///{(tmp_path / 'test.sqlite3').as_posix()}"
        return
    server: PostgresServer = request.getfixturevalue("postgres_server")
    url = server.create_database()
    yield url
    from app.db import get_engine

    get_engine.cache_clear()
    server.drop_database(url)


@pytest.fixture(scope="session")
def stimulus_bundle(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Path:
    """One stimulus bundle for the whole session: the real ``planner generate`` output,
    generated once per planner version into the pytest cache. ``TEST_STIMULI=synthetic``
    (never in CI) uses the small synthetic bundle of tests/support/bundle.py instead, for
    quick runs of the server's tests while the planner changes."""
    if os.environ.get("TEST_STIMULI") != "synthetic" or in_ci():
        cache = Path(request.config.cache.mkdir("calib-stimuli"))
        try:
            return real_bundle(PROJECT_ROOT, cache)
        except PlannerFailed as exc:
            pytest.fail(f"the server's tests need the planner's bundle: {exc}", pytrace=False)
    return write_synthetic_bundle(tmp_path_factory.mktemp("stimuli") / "stimuli.json")


@pytest.fixture(scope="session")
def live_server(
    request: pytest.FixtureRequest,
    tmp_path_factory: pytest.TempPathFactory,
    stimulus_bundle: Path,
) -> Iterator[LiveServer]:
    """``python -m app serve`` in development mode on a free port: on SQLite with one
    worker, or with ``TEST_LIVE_DATABASE=postgresql`` on the throwaway PostgreSQL server
    with ``TEST_LIVE_WORKERS`` (default 4) workers."""
    env = {"CALIB_STIMULI": str(stimulus_bundle)}
    workers = 1
    database = None
    if os.environ.get("TEST_LIVE_DATABASE") == "postgresql":
        postgres: PostgresServer = request.getfixturevalue("postgres_server")
        database = postgres.create_database()
        env["CALIB_DATABASE_URL"] = database
        workers = int(os.environ.get("TEST_LIVE_WORKERS", "4"))
    server = LiveServer(var_dir=tmp_path_factory.mktemp("live-var"), env=env, workers=workers)
    server.start()
    yield server
    server.stop()


@pytest.fixture
def start_live_server(
    tmp_path_factory: pytest.TempPathFactory, stimulus_bundle: Path
) -> Iterator[Callable[..., LiveServer]]:
    """Starts servers of the test's own, like ``live_server`` on SQLite with one worker,
    with extra settings (``env``) and workers: ``start_live_server(env={...}, workers=2)``,
    or the successor of a stopped one (``start_live_server(successor_of=server)``). Every
    one is stopped at the end of the test."""
    servers: list[LiveServer] = []

    def start(
        env: dict[str, str] | None = None,
        successor_of: LiveServer | None = None,
        workers: int = 1,
    ) -> LiveServer:
        if successor_of is not None:
            server = successor_of.successor()
        else:
            server = LiveServer(
                var_dir=tmp_path_factory.mktemp("own-var"),
                env={"CALIB_STIMULI": str(stimulus_bundle), **(env or {})},
                workers=workers,
            )
        servers.append(server)
        server.start()
        return server

    yield start
    for server in servers:
        server.stop()


@pytest.fixture(scope="session")
def parent_page() -> Iterator[ParentPage]:
    """A page of a second local origin that frames the study (see ParentPage)."""
    page = ParentPage()
    page.start()
    yield page
    page.stop()


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    # `-m live` selects the tests that drive the real server, to run them again on
    # PostgreSQL with several workers (see the Makefile's test target).
    for item in items:
        if "live_server" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.live)


@pytest.fixture(scope="session")
def browser() -> Iterator[object]:
    if not Path(CHROMIUM).exists():
        unavailable(f"{CHROMIUM} is not installed (Debian package 'chromium')")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(
            executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS
        )
        yield browser
        browser.close()


@pytest.fixture
def page(browser, request: pytest.FixtureRequest) -> Iterator[object]:  # type: ignore[no-untyped-def]
    context = browser.new_context(viewport={"width": 1280, "height": 900})
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.on("console", lambda msg: errors.append(msg.text) if msg.type == "error" else None)
    page.js_errors = errors  # type: ignore[attr-defined]
    yield page
    ARTIFACTS.mkdir(exist_ok=True)
    name = request.node.name.replace("/", "_").replace("[", "_").replace("]", "")
    try:
        page.screenshot(path=str(ARTIFACTS / f"{name}-final.png"), full_page=True)
    finally:
        context.close()


@pytest.fixture(autouse=True)
def _isolated_settings(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """No test reads the developer's own var/ or CALIB_* variables by accident."""
    for name in list(os.environ):
        if name.startswith("CALIB_"):
            monkeypatch.delenv(name)
    monkeypatch.setenv("CALIB_VAR_DIR", str(tmp_path / "var"))
    monkeypatch.setenv("CALIB_ADAPTIVE_COMPILE", "false")  # see the top of this file
    from app.config import get_settings

    get_settings.cache_clear()
