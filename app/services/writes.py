"""Write transactions of the participant side.

On SQLite, ``BEGIN IMMEDIATE`` makes a second writer wait in SQLite's busy handler,
which polls with growing sleeps (up to 100 ms): under a burst of arrivals, most of a
request's time went into those sleeps. Writers of one process therefore queue on a
lock first, which hands over at once; only writers of other worker processes still
meet the busy handler. PostgreSQL needs no such lock (its row locks queue).
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager

from sqlalchemy.orm import Session

from app.db import write_transaction

_sqlite_writer = threading.RLock()


@contextmanager
def serialized_write(session: Session) -> Iterator[Session]:
    if session.get_bind().dialect.name != "sqlite":
        with write_transaction(session):
            yield session
        return
    if session.in_transaction():
        session.commit()  # never hold a read snapshot while queueing for the lock
    with _sqlite_writer, write_transaction(session):
        yield session
