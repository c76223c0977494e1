"""FastAPI dependencies of the participant API, as Annotated aliases.

Checks run in the order of docs/protocol.md, section 3: the session token (401), then the robot
of the path (404); the body (422) and the step (409) come after, in the route.
"""

from __future__ import annotations

import math
from datetime import UTC, datetime, timedelta
from typing import Annotated

from fastapi import Depends, HTTPException, Request

from app.deps import SessionDep, SettingsDep
from app.ratelimit import RateLimiter
from app.services.answers import touch
from app.services.assignment import abandonment_sweep
from app.services.participant_state import ParticipantState, by_token_hash
from app.services.stimuli import RobotView, get_view
from app.services.study_config import StudyConfig, load_study_config
from app.services.tokens import hash_token

SESSION_COOKIE = "calib_session"
# A GET refreshes the participant's last_seen_at at most this often (answers always do).
TOUCH_EVERY = timedelta(seconds=30)


def _unauthorized(message: str) -> HTTPException:
    return HTTPException(401, message, headers={"WWW-Authenticate": "Bearer"})


async def get_current_participant(
    request: Request, session: SessionDep, settings: SettingsDep
) -> ParticipantState:
    """The participant of the session token: the Bearer header wins over the cookie."""
    token = None
    header = request.headers.get("authorization")
    if header:
        scheme, _, value = header.partition(" ")
        if scheme.lower() != "bearer" or not value.strip():
            raise _unauthorized("The Authorization header must be 'Bearer TOKEN'.")
        token = value.strip()
    else:
        token = request.cookies.get(SESSION_COOKIE)
    if not token:
        raise _unauthorized("No session: please open the study from its link again.")
    participant = by_token_hash(session, hash_token(token))
    if participant is None:
        raise _unauthorized("Unknown session: please open the study from its link again.")
    now = datetime.now(UTC)
    touch(session, participant, now, TOUCH_EVERY)
    abandonment_sweep.run_if_due(session, now, timedelta(minutes=settings.abandon_after_minutes))
    # No release(): the routes run on the event loop right after their dependencies, so
    # the read transaction is not held across a wait; a GET goes on reading in it and an
    # answer commits it before taking the write lock.
    return participant


CurrentParticipant = Annotated[ParticipantState, Depends(get_current_participant)]


async def get_robot(robot: str, participant: CurrentParticipant, session: SessionDep) -> RobotView:
    """The robot of the path, from the participant's own stimulus set, or 404."""
    robots = get_view(session, participant.stimulus_set_id).robots
    if robot not in robots:
        raise HTTPException(404, f"Unknown robot {robot!r}; the robots are {sorted(robots)}.")
    return robots[robot]


RobotParam = Annotated[RobotView, Depends(get_robot)]


async def get_study_config(settings: SettingsDep) -> StudyConfig:
    return load_study_config(settings.study_config)


StudyConfigDep = Annotated[StudyConfig, Depends(get_study_config)]


async def limit_session_creation(request: Request, settings: SettingsDep) -> None:
    """``CALIB_SESSION_RATE_LIMIT`` new sessions a minute per client address (off at 0)."""
    limiter = getattr(request.app.state, "session_limiter", None)
    if limiter is None:
        limiter = RateLimiter(settings.resolved_session_rate_limit)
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
