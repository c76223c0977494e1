"""Which run may send a payout call: a lease on its ``payout_call`` row, in the database.

Payout runs may overlap: two server workers each answering the dashboard's button, the
command beside a worker, servers on several machines sharing one PostgreSQL database.
Only the run that holds a call's lease sends it; the lease is the pair ``lease_owner``
(the run's id, :func:`new_owner`) and ``lease_expires_at``. A run takes it

- for a new call, by inserting the row with the lease already set (:func:`terms`); the
  call's ``unique_token`` is unique, so of two runs inserting the same call one fails;
- for a stored call, with one conditional ``UPDATE ... WHERE`` the call is still to be
  sent and its lease free or expired (:func:`take`),

in a transaction that is committed before the platform hears of the call. On PostgreSQL
the second of two such updates waits for the first to commit, then finds the lease
taken; on SQLite, writers hold the database's lock in turn (``BEGIN IMMEDIATE``). Every
later write of the run to the call (a step of a call of several requests, the platform's
answer) is conditional on the run still holding the lease (:func:`renew`,
:func:`release`), and storing the answer gives the lease back.

A lease lasts :data:`LEASE_TIME`, far longer than one call to a platform may take (each
request times out within two minutes, retries included), and a call of several requests
renews it before each. A lease outlives its run only when the process died in the middle
(killed, the machine down): the call is then in progress until the lease expires, and
the first run after that checks with the platform before it sends anything again (see
app/services/review/payouts.py). The expiry is judged by the clock of the process taking the
lease: machines that share a database keep their clocks in step (NTP), which a lease of
minutes tolerates.

:func:`take`, :func:`renew` and :func:`release` run in the caller's write transaction
(``app.db.write_transaction``), so that a caller can check other rows in the same one.
"""

from __future__ import annotations

import os
import secrets
import socket
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import ColumnElement, or_, update
from sqlalchemy.orm import Session

from app.models import PayoutCall

LEASE_TIME = timedelta(minutes=10)
# The statuses of a call that is still to be sent: never answered, or refused.
TO_SEND = ("pending", "failed")
OWNER_LENGTH = 64  # payout_call.lease_owner


def new_owner() -> str:
    """A run's id: the host, the process and a random part (two runs of one process
    differ)."""
    return f"{socket.gethostname()[:40]}:{os.getpid()}:{secrets.token_hex(4)}"[:OWNER_LENGTH]


def terms(owner: str, now: datetime) -> dict[str, Any]:
    """The lease columns of a call that ``owner`` takes (or renews) at ``now``."""
    return {"lease_owner": owner, "lease_expires_at": now + LEASE_TIME}


def held(call: PayoutCall, now: datetime) -> bool:
    """Whether a run holds a lease on the call that has not expired at ``now``."""
    return (
        call.lease_owner is not None
        and call.lease_expires_at is not None
        and call.lease_expires_at > now
    )


def _free(now: datetime) -> ColumnElement[bool]:
    return or_(
        PayoutCall.lease_owner.is_(None),
        PayoutCall.lease_expires_at.is_(None),
        PayoutCall.lease_expires_at <= now,
    )


def _update(
    session: Session, call: PayoutCall, where: list[ColumnElement[bool]], values: dict[str, Any]
) -> bool:
    result = session.execute(
        update(PayoutCall)
        .where(PayoutCall.id == call.id, *where)
        .values(**values)
        .execution_options(synchronize_session=False)
    )
    session.refresh(call)
    return bool(result.rowcount == 1)  # type: ignore[attr-defined]


def take(session: Session, call: PayoutCall, owner: str, now: datetime) -> bool:
    """Take the lease of a stored call that is still to be sent and whose lease is free or
    expired, counting the attempt (the call is ``pending`` from now on). False: another
    run holds it, or the call was sent or cancelled meanwhile. ``call`` is re-read from
    the database either way."""
    return _update(
        session,
        call,
        [PayoutCall.status.in_(TO_SEND), _free(now)],
        {
            **terms(owner, now),
            "attempts": PayoutCall.attempts + 1,
            "attempted_at": now,
            "status": "pending",
        },
    )


def renew(session: Session, call: PayoutCall, owner: str, now: datetime, **values: Any) -> bool:
    """Store ``values`` and extend the lease from ``now``, if ``owner`` still holds it.
    False: another run took it over (after it expired), and nothing is written."""
    return _update(
        session, call, [PayoutCall.lease_owner == owner], {**values, **terms(owner, now)}
    )


def release(session: Session, call: PayoutCall, owner: str, **values: Any) -> bool:
    """Store ``values`` (the platform's answer) and give the lease back, if ``owner``
    still holds it. False: another run took it over, and nothing is written."""
    return _update(
        session,
        call,
        [PayoutCall.lease_owner == owner],
        {**values, "lease_owner": None, "lease_expires_at": None},
    )
