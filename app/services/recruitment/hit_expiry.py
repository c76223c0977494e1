"""Expiring the MTurk HIT when recruitment closes, by hand or on reaching the targets.

Where recruitment closes, one line (:func:`note_recruitment_closed`) notes the work in
the closing transaction (app.db.after_commit): once that transaction has committed, the
expiry is handed to the app's background worker (app.runtime.Background), as a job is
enqueued once the request that asks for it has committed; a transaction rolled back
hands nothing on. The worker calls MTurk's ``UpdateExpirationForHIT`` with a moment in
the past for every HIT id seen among the MTurk participants of the endpoint's mode
(live, or sandbox with ``CALIB_MTURK_SANDBOX``), every HIT this server created on that
endpoint (``python -m app hits create``) and each of ``CALIB_MTURK_HIT_ID``, unless
recruitment was opened again meanwhile. The request that closed recruitment (a
participant's last answer, on the participant API's Core connection, or the
researcher's switch, on an ORM session) neither waits for MTurk nor fails with it: each
call is stored in ``payout_call`` (action ``expire_hit``) before it is sent, a failure is
logged and shown on the dashboard's overview, and closing again retries. The app's
platforms are its runtime's (app.runtime.runtime_of, from the session or connection);
without MTurk credentials, or on a session of no app, closing does nothing more.
"""

from __future__ import annotations

import logging
import uuid
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import Connection, Engine, select
from sqlalchemy.orm import Session

from app.db import after_commit, write_transaction
from app.models import MTurkHit, Participant, PayoutCall, Study
from app.runtime import Runtime, runtime_of
from app.services.recruitment.platforms import Outcome, Platforms
from app.vocabulary import STUDY_ID

log = logging.getLogger("calib.payouts")


def note_recruitment_closed(db: Session | Connection) -> None:
    """Recruitment was closed in ``db``'s open transaction: expire the HITs once it commits.
    Costs a dictionary lookup (and, with MTurk credentials, a job for the app's worker)."""
    runtime = runtime_of(db)
    if runtime is not None and runtime.platforms.mturk is not None:
        after_commit(db, lambda: runtime.background.submit(_expire_if_closed, runtime))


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
            except Exception as exc:  # a failure is stored, never raised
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


def _expire_if_closed(runtime: Runtime) -> None:
    """The worker's job, after the closing commit: expire the HITs, unless recruitment
    was opened again since (then they are left as they are)."""
    with runtime.engine.connect() as conn:
        is_open = conn.execute(select(Study.recruitment_open).where(Study.id == STUDY_ID)).scalar()
    if is_open:
        log.info("recruitment was opened again: the HITs are left as they are")
        return
    expire_hits(runtime.engine, runtime.platforms)
