"""Deleting a participant at their request (the consent promises it).

Every row the participant's run left goes: the instruction attempts, the demonstration
views, the estimates and probes, the planned demonstrations, the game's moves, the
ratings, the demographics, the review, the timeline's events, and the participant row
with its identifiers (worker, assignment and HIT ids, user agent, token hash). The
exports and the analysis read those tables, so they no longer hold the participant; the
analysis's in-process caches follow the data's fingerprint, and the answers cached for
the participant are dropped here.

Payout calls are records of money sent (or asked for) and stay, so that an audit of the
study's payments still adds up: each keeps its platform, action, amount, status and
times, loses its link to the participant, has the worker, assignment and participant ids
replaced by ``[deleted]`` wherever they appear (the request, the platform's answer, an
error), and points at the deletion's audit row (``payout_call.deletion_id``).

The audit row (:class:`app.models.Deletion`) keeps when, a keyed hash of the worker ID
(HMAC-SHA256 under the server's secret key, of the ID casefolded, as workers are
compared), the run's mode, source, study (HIT) and condition, and how many rows went.
An arrival of the same worker in the same mode is refused by that hash, as a repeat
worker is (app/services/participant/assignment.py). The hash follows the secret key: after the key
changes, an earlier deletion no longer recognises its worker.

A deletion takes the participant's row lock first, as a payout run does to claim a
call, so a run never sends a call of a participant deleted meanwhile. While one of the
participant's calls is being sent (its lease held), the deletion is refused (409): the
platform's answer must not be written back into a scrubbed call.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import delete, func, select
from sqlalchemy.orm import Session

from app.db import write_transaction
from app.models import (
    Deletion,
    Demographics,
    DemoView,
    Estimate,
    Event,
    GameMove,
    InstructionAttempt,
    Participant,
    PayoutCall,
    PlannedDemo,
    Probe,
    Rating,
    Review,
)
from app.services.analysis import observations
from app.services.participant.tokens import deleted_worker_hash
from app.services.review import leases
from app.services.review.dashboard import NotFound

# Every table holding a participant's rows, in the order they are removed (the
# participant row last: the others refer to it).
PARTICIPANT_TABLES: tuple[type[Any], ...] = (
    InstructionAttempt,
    DemoView,
    Estimate,
    Probe,
    PlannedDemo,
    GameMove,
    Rating,
    Demographics,
    Review,
    Event,
)
REDACTED = "[deleted]"
# An identifier shorter than this is redacted only where it is the whole text, never
# inside one (a short ID inside "0.60" would be a digit of the amount). Platforms' IDs,
# the only ones in payout calls, are far longer.
MIN_INNER = 6


class UnknownWorker(LookupError):
    """No participant took part with this worker ID (404; nothing is deleted)."""


class DeletionConflict(Exception):
    """The deletion cannot be made now (409): a payout call of the run is being sent."""


def _redact(value: Any, identifiers: Collection[str]) -> Any:
    """``value`` with every identifier replaced by ``[deleted]``, inside texts too (a
    Prolific bonus's CSV line, an MTurk error naming the assignment)."""
    if isinstance(value, str):
        if value in identifiers:
            return REDACTED
        for identifier in identifiers:
            if len(identifier) >= MIN_INNER:
                value = value.replace(identifier, REDACTED)
        return value
    if isinstance(value, Mapping):
        return {k: _redact(v, identifiers) for k, v in value.items()}
    if isinstance(value, list):
        return [_redact(v, identifiers) for v in value]
    return value


def _remove(
    session: Session, participant: Participant, requested_by: str, by: str, secret_key: str
) -> dict[str, Any]:
    """Delete one participant's rows in the caller's write transaction; the audit row."""
    now = datetime.now(UTC)
    calls = list(
        session.scalars(select(PayoutCall).where(PayoutCall.participant_id == participant.id))
    )
    for call in calls:
        if leases.held(call, now):
            raise DeletionConflict(
                f"A payout call of this participant ({call.platform} {call.action}) is being "
                "sent now; delete them once it is answered (in at most "
                f"{int(leases.LEASE_TIME.total_seconds() // 60)} minutes)."
            )
    rows: dict[str, int] = {}
    for table in PARTICIPANT_TABLES:
        result = session.execute(
            delete(table)
            .where(table.participant_id == participant.id)
            .execution_options(synchronize_session=False)
        )
        rows[table.__tablename__] = int(result.rowcount)  # type: ignore[attr-defined]
    audit = Deletion(
        deleted_at=now,
        worker_hash=deleted_worker_hash(secret_key, participant.worker_id),
        mode=participant.mode,
        source=participant.source,
        hit_id=participant.hit_id,
        condition=participant.condition,
        status=participant.status,
        requested_by=requested_by,
        deleted_by=by,
        rows_removed=0,
        rows={},
    )
    session.add(audit)
    session.flush()
    identifiers = [
        i for i in (participant.worker_id, participant.assignment_id, participant.public_id) if i
    ]
    for call in calls:
        call.participant_id = None
        call.deletion_id = audit.id
        call.request = _redact(call.request, identifiers)
        call.response = _redact(call.response, identifiers)
        call.error = _redact(call.error, identifiers)
        call.unique_token = call.unique_token.replace(participant.public_id, f"deleted{call.id}")
    # The calls let go of the participant before its row goes.
    session.flush()
    public_id = participant.public_id
    session.delete(participant)
    session.flush()
    rows["participant"] = 1
    audit.rows = {**rows, "payout_call_kept": len(calls)}
    audit.rows_removed = sum(rows.values())
    session.flush()
    observations.forget(public_id)
    return {
        "id": public_id,
        "deletion_id": audit.id,
        "deleted_at": now.isoformat(),
        "mode": audit.mode,
        "rows_removed": audit.rows_removed,
        "rows": audit.rows,
    }


def delete_participant(
    session: Session, public_id: str, secret_key: str, by: str
) -> dict[str, Any]:
    """Delete the participant of this public id; :class:`NotFound` if there is none."""
    with write_transaction(session):
        participant = session.scalars(
            select(Participant).where(Participant.public_id == public_id).with_for_update()
        ).first()
        if participant is None:
            raise NotFound(public_id)
        return _remove(session, participant, "participant", by, secret_key)


def delete_worker(
    session: Session, worker_id: str, secret_key: str, by: str
) -> list[dict[str, Any]]:
    """Delete every run of this worker (one a mode, at most), compared as workers are
    (casefolded); :class:`UnknownWorker` if there is none, and nothing is deleted."""
    with write_transaction(session):
        people = list(
            session.scalars(
                select(Participant)
                .where(Participant.worker_key == worker_id.casefold())
                .order_by(Participant.id)
                .with_for_update()
            )
        )
        if not people:
            raise UnknownWorker(worker_id)
        return [_remove(session, p, "worker_id", by, secret_key) for p in people]


def recent(session: Session, limit: int = 20) -> dict[str, Any]:
    """The audit's latest rows, for the dashboard (no worker ID: there is none to show)."""
    rows = session.scalars(select(Deletion).order_by(Deletion.id.desc()).limit(limit)).all()
    return {
        "total": int(session.execute(select(func.count()).select_from(Deletion)).scalar_one()),
        "latest": [
            {
                "deletion_id": d.id,
                "deleted_at": d.deleted_at.isoformat(),
                "mode": d.mode,
                "source": d.source,
                "condition": d.condition,
                "status": d.status,
                "requested_by": d.requested_by,
                "rows_removed": d.rows_removed,
            }
            for d in rows
        ],
    }
