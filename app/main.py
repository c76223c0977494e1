"""The FastAPI application factory."""

from __future__ import annotations

import asyncio
import gc
import logging
import signal
import threading
from collections.abc import AsyncIterator, Iterator
from contextlib import asynccontextmanager, contextmanager
from types import FrameType
from typing import Any

import psycopg
import sqlalchemy.exc
from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles
from sqlalchemy.orm import sessionmaker

from app import __version__
from app.config import PROJECT_ROOT, Settings, get_settings
from app.db import (
    AUTOCOMMIT_READS,
    PRIVATE_DIR_MODE,
    get_engine,
    make_private,
)
from app.routes import admin_api, admin_pages, health, pages, participant_api
from app.runtime import RUNTIME_KEY, Runtime
from app.security import BodyLimit, SecurityHeadersMiddleware
from app.services.adaptive import adaptive
from app.services.participant.participant_store import STATEMENTS_OPTION
from app.services.recruitment.platforms import Platforms

logger = logging.getLogger("uvicorn.error")


def _start_live_planning(app: FastAPI) -> list[Any]:
    """When the study runs the adaptive condition, its pool of warm solvers starts with
    the server (section 9); for the paper's design nothing starts. Returns the futures
    that are done when the solvers are warm."""
    from sqlalchemy import select

    from app.models import Study
    from app.services.study.stimuli import get_bundle, get_view
    from app.services.study.study_config import load_study_config
    from app.vocabulary import ADAPTIVE, STUDY_ID

    runtime: Runtime = app.state.runtime
    settings = runtime.settings
    if ADAPTIVE not in load_study_config(settings.study_config).conditions:
        return []
    try:
        with runtime.engine.connect() as db:
            set_id = db.scalar(select(Study.stimulus_set_id).where(Study.id == STUDY_ID))
            if set_id is None:
                return []
            bundle = get_bundle(db, set_id)
            robots = list(get_view(db, set_id).robots.values())
        return adaptive.start(runtime.planning, settings, robots, bundle)
    except Exception:  # noqa: BLE001 - the pool starts on first use instead
        logging.getLogger("calib.adaptive").exception("the live planners did not start")
        return []


@contextmanager
def _told_to_stop(stopping: asyncio.Event) -> Iterator[None]:
    """Sets ``stopping`` on SIGTERM or SIGINT, then hands the signal on to the handler in
    place (uvicorn's, which stops the server once its start-up is done): so that a start-up
    step that waits (the solvers' warm-up) can end at once. Only the main thread can
    listen to signals; elsewhere (an app in a test's thread) nothing is set."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    loop = asyncio.get_running_loop()
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGTERM, signal.SIGINT)}

    def handler(sig: int, frame: FrameType | None) -> None:
        loop.call_soon_threadsafe(stopping.set)
        before = previous[signal.Signals(sig)]
        if callable(before):
            before(sig, frame)
        elif before == signal.SIG_DFL:  # no server's handler: the signal's own action
            signal.signal(sig, signal.SIG_DFL)
            signal.raise_signal(sig)

    for sig in previous:
        signal.signal(sig, handler)
    try:
        yield
    finally:
        for sig, before in previous.items():
            signal.signal(sig, before)


@asynccontextmanager
async def _lifespan(app: FastAPI) -> AsyncIterator[None]:
    runtime: Runtime = app.state.runtime
    stopping = asyncio.Event()
    with _told_to_stop(stopping):
        app.state.warm_solvers = await adaptive.wait_warm(_start_live_planning(app), stopping)
    # What start-up built (modules, routes, the stimuli's views) lives as long as the
    # server: frozen out of the garbage collector's generations, it is no longer walked by
    # each full collection that requests' short-lived objects set off.
    gc.collect()
    gc.freeze()
    yield
    adaptive.stop(runtime.planning)
    runtime.background.close()


def create_app(settings: Settings | None = None, platforms: Platforms | None = None) -> FastAPI:
    """The app; ``platforms`` (the recruiting platforms' clients) default to those the
    settings' credentials give."""
    settings = settings or get_settings()
    # The interactive docs and the schema map every route for whoever asks: in production
    # they are not served (404); in development they are, at /docs, /redoc, /openapi.json.
    public_docs = not settings.is_production
    app = FastAPI(
        title="calib study server",
        version=__version__,
        docs_url="/docs" if public_docs else None,
        redoc_url="/redoc" if public_docs else None,
        openapi_url="/openapi.json" if public_docs else None,
        lifespan=_lifespan,
    )
    app.state.settings = settings
    # The var folder holds the secrets, the SQLite database and its backups: the server's
    # user's alone (0700), even where it was created with the umask's mode.
    make_private(settings.var_dir, PRIVATE_DIR_MODE)
    engine = get_engine(settings.resolved_database_url)
    platforms = platforms or Platforms.from_settings(settings)
    # What this app owns (app.runtime): its solver pool, its background worker, and what
    # they keep; started and stopped by the lifespan. Its sessions and the participant
    # API's connections carry it, for the services that are given only those (closing
    # recruitment expires the MTurk HIT, a live arrival checks Prolific's returns).
    runtime = Runtime(settings, engine, platforms, adaptive.Planning())
    app.state.runtime = runtime
    app.state.engine = engine
    app.state.platforms = platforms
    app.state.sessionmaker = sessionmaker(
        bind=engine, expire_on_commit=False, info={RUNTIME_KEY: runtime}
    )
    # The participant API works on Core connections of the same engine (no ORM session).
    app.state.participant_engine = engine.execution_options(
        **AUTOCOMMIT_READS,
        **{RUNTIME_KEY: runtime, STATEMENTS_OPTION: settings.participant_statements},
    )
    # The largest real body (an estimate, a page event, the demographics' feedback) is a
    # few KiB; anything far beyond is refused with 413 before it is read into memory.
    app.add_middleware(BodyLimit, max_bytes=settings.max_body_bytes)
    app.add_middleware(SecurityHeadersMiddleware, frame_ancestors=settings.resolved_frame_ancestors)
    # Routes are matched in order: the participant API, which takes nearly every
    # request, comes first.
    app.include_router(participant_api.router)
    app.include_router(participant_api.arrivals)
    participant_api.install_error_handlers(app)
    app.mount("/static", StaticFiles(directory=PROJECT_ROOT / "static"), name="static")
    app.include_router(health.router)
    app.include_router(pages.router)
    app.include_router(admin_api.router)
    admin_api.install_error_handlers(app)
    app.include_router(admin_pages.router)
    admin_pages.install_error_handlers(app)
    install_outage_handler(app)
    return app


# A database that cannot be reached (stopped, restarting, failed over, out of
# connections): the driver's and SQLAlchemy's errors for it. Not an error of the request,
# and over in a moment: 503 with Retry-After, which the participant's page turns into
# "briefly unavailable" and retries, never a 500 with a traceback.
UNAVAILABLE: tuple[type[Exception], ...] = (
    sqlalchemy.exc.OperationalError,
    sqlalchemy.exc.InterfaceError,
    sqlalchemy.exc.TimeoutError,
    psycopg.OperationalError,
    psycopg.InterfaceError,
)
RETRY_AFTER_S = 5


def install_outage_handler(app: FastAPI) -> None:
    async def _unavailable(request: Request, exc: Exception) -> JSONResponse:
        # One line, no traceback: an outage answers every request so, and the log would
        # otherwise fill with the same one.
        logger.warning(
            "database unavailable answering %s %s: %s",
            request.method,
            request.url.path,
            type(exc).__name__,
        )
        return JSONResponse(
            {"detail": "unavailable"}, 503, headers={"Retry-After": str(RETRY_AFTER_S)}
        )

    for kind in UNAVAILABLE:
        app.add_exception_handler(kind, _unavailable)
