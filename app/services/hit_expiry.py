"""Expiring the MTurk HIT when recruitment closes, by hand or on reaching the targets.

Where recruitment closes, one line (:func:`note_recruitment_closed`) hands the work to a
thread of its own, which waits until the closing transaction has committed (it reads the
study row until recruitment shows closed; a transaction rolled back leaves it open, and
then nothing is done), then calls MTurk's ``UpdateExpirationForHIT`` with a moment in
the past for every HIT id seen among the MTurk participants of the endpoint's mode
(live, or sandbox with ``CALIB_MTURK_SANDBOX``), every HIT this server created on that
endpoint (``python -m app hits create``) and each of ``CALIB_MTURK_HIT_ID``. The
request that closed recruitment (a participant's last answer, on the participant API's
Core connection, or the researcher's switch, on an ORM session) neither waits for MTurk
nor fails with it: each call is stored in ``payout_call`` (action ``expire_hit``) before
it is sent, a failure is logged and shown on the dashboard's overview, and closing again
retries. The app registers its platforms for its database engine (:func:`install`);
without MTurk credentials nothing is registered and closing does nothing more.
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import Connection, Engine, select
from sqlalchemy.orm import Session

from app.db import database_key, write_transaction
from app.models import MTurkHit, Participant, PayoutCall, Study
from app.services.platforms import Outcome, Platforms
from app.vocabulary import STUDY_ID

log = logging.getLogger("calib.payouts")

# How long the thread waits for the closing transaction to commit.
COMMIT_WAIT_S = 10.0
_POLL_S = 0.05
# The engine and platforms of the app serving each database (the latest app made for
# it), by database: a request may close recruitment on an engine derived from the app's
# (the participant API's, with its own execution options).
_PLATFORMS: dict[str, tuple[Engine, Platforms]] = {}
_THREADS: list[threading.Thread] = []
_THREADS_LOCK = threading.Lock()


def install(engine: Engine, platforms: Platforms) -> None:
    """Closing recruitment on ``engine``'s database expires the HITs through ``platforms``
    (with MTurk credentials; without, it does nothing)."""
    if platforms.mturk is None:
        _PLATFORMS.pop(database_key(engine), None)
    else:
        _PLATFORMS[database_key(engine)] = (engine, platforms)


def note_recruitment_closed(db: Session | Connection) -> None:
    """Recruitment was closed in ``db``'s open transaction: expire the HITs once it commits.
    Costs a dictionary lookup (and, with MTurk credentials, a thread's start)."""
    installed = _PLATFORMS.get(database_key(db))
    if installed is not None:
        _in_background(*installed)


def hit_ids(session: Session, platforms: Platforms) -> list[str]:
    mode = "sandbox" if platforms.mturk_sandbox else "live"
    seen = session.scalars(
        select(Participant.hit_id)
        .where(Participant.source == "mturk", Participant.mode == mode, Participant.hit_id != "")
        .distinct()
    ).all()
    # The HITs this server created on the endpoint (python -m app hits create), whether or
    # not anyone arrived through them yet.
    created = session.scalars(
        select(MTurkHit.hit_id).where(
            MTurkHit.sandbox == platforms.mturk_sandbox,
            MTurkHit.status == "created",
            MTurkHit.hit_id.is_not(None),
        )
    ).all()
    return list(
        dict.fromkeys([*platforms.mturk_hit_ids, *sorted({*seen, *(h for h in created if h)})])
    )


def expire_hits(engine: Engine, platforms: Platforms) -> list[dict[str, Any]]:
    """Expire every HIT of the study now; each call recorded before it is sent."""
    mturk = platforms.mturk
    if mturk is None:
        return []
    results = []
    with Session(engine, expire_on_commit=False) as session:
        for hit in hit_ids(session, platforms):
            now = datetime.now(UTC)
            call = PayoutCall(
                participant_id=None,
                platform="mturk",
                action="expire_hit",
                sandbox=mturk.sandbox,
                request={"HITId": hit},
                unique_token=f"expire_hit-{uuid.uuid4().hex}",
                status="pending",
                stage="",
                attempts=1,
                created_at=now,
                attempted_at=now,
            )
            with write_transaction(session):
                session.add(call)
            try:
                outcome = mturk.expire_hit(hit)
            except Exception as exc:  # never let the thread die silently
                log.exception("expiring HIT %s failed unexpectedly", hit)
                outcome = Outcome("failed", error=f"{type(exc).__name__}: {exc}")
            with write_transaction(session):
                call.status = "sent" if outcome.status == "sent" else "failed"
                call.error = outcome.error
                call.response = outcome.response
                if outcome.status == "sent":
                    call.sent_at = datetime.now(UTC)
            if outcome.status != "sent":
                log.warning("expiring HIT %s failed: %s", hit, outcome.error)
            results.append({"hit_id": hit, "status": call.status, "error": call.error})
    return results


def _closed_once_committed(engine: Engine) -> bool:
    """Whether recruitment shows closed within COMMIT_WAIT_S (the closing transaction
    committed); False if it stays open (rolled back, or reopened at once)."""
    deadline = time.monotonic() + COMMIT_WAIT_S
    with engine.connect() as conn:
        while True:
            is_open = conn.execute(
                select(Study.recruitment_open).where(Study.id == STUDY_ID)
            ).scalar_one_or_none()
            conn.rollback()  # the next read sees what was committed since
            if is_open is False:
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(_POLL_S)


def _in_background(engine: Engine, platforms: Platforms) -> None:
    def run() -> None:
        try:
            if _closed_once_committed(engine):
                expire_hits(engine, platforms)
            else:
                log.info("recruitment did not stay closed: the HITs are left as they are")
        except Exception:
            log.exception("expiring the HITs failed")

    thread = threading.Thread(target=run, name="calib-hit-expiry", daemon=True)
    with _THREADS_LOCK:
        _THREADS[:] = [t for t in _THREADS if t.is_alive()]
        _THREADS.append(thread)
    thread.start()


def wait(timeout: float = 20.0) -> None:
    """Wait for the expiries under way (for tests and shutdown)."""
    with _THREADS_LOCK:
        threads = list(_THREADS)
    for thread in threads:
        thread.join(timeout)
