"""What a participant API request needs, resolved once per request.

FastAPI solves each dependency of a route as its own step, with its own bookkeeping; for
a request whose own work is a millisecond, a tree of small dependencies (settings, a
session, the participant, the robot, the study config) cost a third of the server's
CPU. A participant route is therefore a :class:`ParticipantRoute`, which resolves all of
them at once, before FastAPI's own handling, and hands them to the route as one value.

Checks run in the order of docs/protocol.md, section 3: the session token (401), then the
robot of the path (404); the body (422) and the step (409) come after, in the route.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Coroutine, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Annotated, Any

from fastapi import Depends, HTTPException, Request, Response
from fastapi.routing import APIRoute
from sqlalchemy import Connection, Engine

from app.config import Settings
from app.ratelimit import RateLimiter
from app.services.participant.answers import touch
from app.services.participant.assignment import abandonment_sweep
from app.services.participant.participant_state import ParticipantState
from app.services.participant.participant_store import ParticipantStore
from app.services.participant.tokens import hash_token
from app.services.study.stimuli import RobotView, get_view
from app.services.study.study_config import StudyConfig, load_study_config

SESSION_COOKIE = "calib_session"
# A GET refreshes the participant's last_seen_at at most this often (answers always do).
TOUCH_EVERY = timedelta(seconds=30)


def _unauthorized(message: str) -> HTTPException:
    return HTTPException(401, message, headers={"WWW-Authenticate": "Bearer"})


def _token(request: Request) -> str:
    """The session token: the Bearer header wins over the cookie."""
    header = request.headers.get("authorization")
    if header:
        scheme, _, value = header.partition(" ")
        if scheme.lower() != "bearer" or not value.strip():
            raise _unauthorized("The Authorization header must be 'Bearer TOKEN'.")
        return value.strip()
    token = request.cookies.get(SESSION_COOKIE)
    if not token:
        raise _unauthorized("No session: please open the study from its link again.")
    return token


@dataclass
class ParticipantRequest:
    """A participant's request: its database connection (Core, no ORM session), the
    participant of its token, the robot of its path (if it has one) and the settings.

    A route that waits a long time (the adaptive condition's plan) gives the connection
    back first (:meth:`release`); ``db`` takes another from the pool when next used."""

    engine: Engine
    _db: Connection | None
    participant: ParticipantState
    settings: Settings
    _robot: RobotView | None = None

    @property
    def db(self) -> Connection:
        if self._db is None:
            self._db = self.engine.connect()
        return self._db

    def release(self) -> None:
        """Give the connection back to the pool (no transaction may be open on it)."""
        if self._db is not None:
            self._db.close()
            self._db = None

    @property
    def robot(self) -> RobotView:
        assert self._robot is not None, "a route without {robot} in its path"
        return self._robot

    @property
    def study_config(self) -> StudyConfig:
        return load_study_config(self.settings.study_config)


@contextmanager
def participant_request(request: Request) -> Iterator[ParticipantRequest]:
    settings: Settings = request.app.state.settings
    token = _token(request)
    # The engine's options are AUTOCOMMIT_READS (set once; see app.main).
    engine: Engine = request.app.state.participant_engine
    # Taken from the pool here and given back as soon as the route has returned its
    # answer. The route runs on the event loop right after this, so no transaction is
    # held across a wait. Its reads need no snapshot (on SQLite they run outside a
    # transaction): an answer claims the participant's row under the write lock, which
    # re-checks what was read here.
    db = engine.connect()
    call = None
    try:
        participant = ParticipantStore(db).by_token_hash(hash_token(token))
        if participant is None:
            raise _unauthorized("Unknown session: please open the study from its link again.")
        robot = None
        name = request.path_params.get("robot")
        if name is not None:
            robots = get_view(db, participant.stimulus_set_id).robots
            if name not in robots:
                raise HTTPException(
                    404, f"Unknown robot {name!r}; the robots are {sorted(robots)}."
                )
            robot = robots[name]
        now = datetime.now(UTC)
        touch(db, participant, now, TOUCH_EVERY)
        abandonment_sweep.run_if_due(db, now, timedelta(minutes=settings.abandon_after_minutes))
        call = ParticipantRequest(engine, db, participant, settings, robot)
        yield call
    finally:
        if call is not None:
            call.release()
        else:
            db.close()


_SCOPE_KEY = "calib.participant_request"


class ParticipantRoute(APIRoute):
    """A route of a participant's session: the participant is resolved before FastAPI
    reads the body (so 401 and 404 come before 422), outside its dependency machinery,
    and the route reads it with :func:`current`."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def with_participant(request: Request) -> Response:
            with participant_request(request) as call:
                request.scope[_SCOPE_KEY] = call
                return await handler(request)

        return with_participant


def current(request: Request) -> ParticipantRequest:
    """The participant request of a :class:`ParticipantRoute`."""
    call: ParticipantRequest = request.scope[_SCOPE_KEY]
    return call


async def get_study_config(request: Request) -> StudyConfig:
    return load_study_config(request.app.state.settings.study_config)


StudyConfigDep = Annotated[StudyConfig, Depends(get_study_config)]


async def limit_session_creation(request: Request) -> None:
    """``CALIB_SESSION_RATE_LIMIT`` new sessions a minute per client address (off at 0)."""
    limiter = getattr(request.app.state, "session_limiter", None)
    if limiter is None:
        limiter = RateLimiter(request.app.state.settings.resolved_session_rate_limit)
        request.app.state.session_limiter = limiter
    if not limiter.enabled:
        return
    allowed, wait_s = limiter.allow(request.client.host if request.client else "unknown")
    if not allowed:
        raise HTTPException(
            429,
            f"Too many new sessions from this address; please wait {math.ceil(wait_s)} s.",
            headers={"Retry-After": str(math.ceil(wait_s))},
        )


SessionRateLimit = Depends(limit_session_creation)
