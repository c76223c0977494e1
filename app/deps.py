"""FastAPI dependencies, as Annotated aliases."""

from __future__ import annotations

from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, HTTPException, Path, Request
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from app.config import Settings
from app.services.review import dashboard
from app.services.study import auth
from app.services.study.stimuli import get_bundle
from planner.stimuli import Bundle

# Dependencies that do no I/O are ``async def``: FastAPI runs a plain ``def`` dependency in
# its thread pool, and each such hop costs more than the work of most of them.


async def get_app_settings(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


async def get_session(request: Request) -> AsyncIterator[Session]:
    # Creating a Session opens nothing; its connection is taken on first use, in the
    # route's own thread.
    with request.app.state.sessionmaker() as session:
        yield session


SettingsDep = Annotated[Settings, Depends(get_app_settings)]
SessionDep = Annotated[Session, Depends(get_session)]


# -- researchers -----------------------------------------------------------------------------


class AdminLoginRequired(Exception):
    """A dashboard page asked for without a valid session: main.py redirects to the login."""

    def __init__(self, next_path: str) -> None:
        super().__init__(next_path)
        self.next_path = next_path


async def _admin_session(request: Request, settings: Settings) -> auth.AdminSession | None:
    """The session of the request's cookie if it is genuine, unexpired, and its stored row
    says it is still live (not logged out); else ``None``."""
    session = auth.read_session(settings.secret_key, request.cookies.get(auth.SESSION_COOKIE))
    if session is None:
        return None
    live = await run_in_threadpool(_stored_session_is_live, request, session.sid)
    return session if live else None


def _stored_session_is_live(request: Request, sid: str) -> bool:
    # A session of its own, closed at once: no transaction stays open while the route waits.
    with request.app.state.sessionmaker() as db:
        return auth.session_is_live(db, sid)


async def require_admin_api(request: Request, settings: SettingsDep) -> str:
    """``/api/admin/*``: the Bearer token, or the dashboard's session (with its CSRF header
    on anything but GET/HEAD). Returns how the researcher authenticated."""
    token = auth.bearer_token(request.headers.get("Authorization"))
    if token is not None:
        if auth.same_secret(token, settings.admin_token):
            return "token"
        raise HTTPException(401, "invalid admin token", {"WWW-Authenticate": "Bearer"})
    session = await _admin_session(request, settings)
    if session is None:
        raise HTTPException(401, "admin credentials required", {"WWW-Authenticate": "Bearer"})
    if request.method not in ("GET", "HEAD") and not auth.same_secret(
        request.headers.get(auth.CSRF_HEADER), session.csrf
    ):
        raise HTTPException(403, "missing or invalid CSRF token")
    return "session"


async def require_admin_page(request: Request, settings: SettingsDep) -> auth.AdminSession:
    """Dashboard pages: a valid session cookie, else a redirect to the login page."""
    session = await _admin_session(request, settings)
    if session is None:
        target = request.url.path + (f"?{request.url.query}" if request.url.query else "")
        raise AdminLoginRequired(target)
    return session


AdminUser = Annotated[str, Depends(require_admin_api)]
AdminPage = Annotated[auth.AdminSession, Depends(require_admin_page)]


# -- what admin routes load, or 404 ----------------------------------------------------------
# Plain ``def``: they query the database, and the admin routes run in the thread pool.


# A participant's public id as the path gives it: printable and short. A NUL or another
# control character is a 422 before any query (PostgreSQL refuses a NUL in a string, and
# the log would write it as is).
ParticipantIdPath = Annotated[
    str, Path(min_length=1, max_length=64, pattern=r"^[^\x00-\x1f\x7f]+$")
]


def known_participant(participant_id: ParticipantIdPath, session: SessionDep) -> str:
    """The public id of the path, if such a participant exists; else 404."""
    if not dashboard.participant_exists(session, participant_id):
        raise HTTPException(404, "unknown participant")
    return participant_id


@dataclass(frozen=True)
class StoredBundle:
    stimulus_set_id: int
    bundle: Bundle


def current_bundle(session: SessionDep) -> StoredBundle:
    """The stimulus set new participants get (or the latest stored), parsed; else 404."""
    stimulus_set = dashboard.current_stimulus_set(session)
    if stimulus_set is None:
        raise HTTPException(404, "no stimulus set is stored yet")
    return StoredBundle(stimulus_set.id, get_bundle(session, stimulus_set.id))


KnownParticipant = Annotated[str, Depends(known_participant)]
CurrentBundle = Annotated[StoredBundle, Depends(current_bundle)]
