"""What one app owns while it serves: made by :func:`app.main.create_app`, stopped by its
lifespan, fresh for every app (a test's app shares nothing with the one before).

Routes get it through :data:`RuntimeDep` (or ``request.app.state.runtime``). Services that
are handed only a database session or connection find the runtime of the app that made
it with :func:`runtime_of`: the app's sessionmaker carries it in each session's ``info``
and the participant API's engine in its execution options. A session or connection of
no app (a command, a test's own) has none, and what needs one does nothing more.
"""

from __future__ import annotations

import concurrent.futures
import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Annotated, Any

from fastapi import Depends, Request
from sqlalchemy import Connection, Engine
from sqlalchemy.orm import Session

from app.config import Settings
from app.services.recruitment.platforms import Platforms
from app.services.study.auth import LoginThrottle

if TYPE_CHECKING:
    from app.services.adaptive.adaptive import Planning

log = logging.getLogger("calib.runtime")

# The key of the runtime in a session's info and in an engine's execution options.
RUNTIME_KEY = "calib_runtime"
# How long the app's end waits for the work under way (an MTurk or Prolific call).
STOP_WAIT_S = 20.0


class Background:
    """The app's worker for what a request hands on instead of waiting for: the HITs'
    expiry once recruitment closed (after the closing commit), Prolific's check of
    returned submissions. One thread, started with the first job; :meth:`wait` waits
    for the jobs handed on so far (tests, and the app's end)."""

    def __init__(self) -> None:
        self._executor = concurrent.futures.ThreadPoolExecutor(
            max_workers=1, thread_name_prefix="calib-background"
        )
        self._futures: set[concurrent.futures.Future[None]] = set()
        self._lock = threading.Lock()
        self._closed = False

    def submit(self, fn: Callable[..., Any], *args: Any) -> None:
        def run() -> None:
            try:
                fn(*args)
            except Exception:  # never let the work fail silently
                log.exception("background work %s failed", getattr(fn, "__name__", fn))

        with self._lock:
            if self._closed:
                log.warning("the app has stopped: %s is not run", getattr(fn, "__name__", fn))
                return
            future = self._executor.submit(run)
            self._futures.add(future)
        future.add_done_callback(self._forget)

    def _forget(self, future: concurrent.futures.Future[None]) -> None:
        with self._lock:
            self._futures.discard(future)

    def wait(self, timeout: float = STOP_WAIT_S) -> None:
        """Wait (up to ``timeout``) for the jobs handed on so far."""
        with self._lock:
            pending = list(self._futures)
        concurrent.futures.wait(pending, timeout)

    def close(self, timeout: float = STOP_WAIT_S) -> None:
        """Take no more jobs, wait up to ``timeout`` for those under way, drop the rest."""
        with self._lock:
            self._closed = True
        self.wait(timeout)
        self._executor.shutdown(wait=False, cancel_futures=True)


@dataclass
class Runtime:
    """The app's own state. ``planning``: the adaptive condition's solver pool and the
    plans under way (app.services.adaptive.adaptive); ``prolific_due``: when the next check of
    Prolific's returned submissions may start (time.monotonic); ``login_throttle``: the
    dashboard login's wrong passwords by address; ``stimulus_hashes``: each stored
    stimulus set's content hash (a stored set never changes)."""

    settings: Settings
    engine: Engine
    platforms: Platforms
    planning: Planning
    background: Background = field(default_factory=Background)
    prolific_due: float = 0.0
    login_throttle: LoginThrottle = field(default_factory=LoginThrottle)
    stimulus_hashes: dict[int, str] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def close(self) -> None:
        self.planning.close()
        self.background.close()


def runtime_of(db: Session | Connection) -> Runtime | None:
    """The runtime of the app whose session or connection ``db`` is (one dictionary
    lookup), or ``None``."""
    if isinstance(db, Session):
        found = db.info.get(RUNTIME_KEY)
    else:
        found = db.get_execution_options().get(RUNTIME_KEY)
    return found if isinstance(found, Runtime) else None


async def get_runtime(request: Request) -> Runtime:
    runtime: Runtime = request.app.state.runtime
    return runtime


RuntimeDep = Annotated[Runtime, Depends(get_runtime)]
