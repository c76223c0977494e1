"""Engine and sessions. SQLite runs in WAL mode with a busy timeout; PostgreSQL via psycopg 3.

The SQLite database holds every participant's answers and worker ID: a folder the server
creates for it is readable by the server's user only (0700), the file itself (and its
-wal and -shm companions) 0600; a database file the server owns that is looser (from
before) is tightened.
"""

from __future__ import annotations

import logging
import os
import stat
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from functools import lru_cache
from pathlib import Path
from threading import RLock
from weakref import WeakKeyDictionary

from sqlalchemy import Connection, Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, SessionTransaction, sessionmaker

SQLITE_BUSY_TIMEOUT_MS = 30_000
# SQLite has one writer at a time. Within a process, writers queue on this lock instead
# of in SQLite's busy handler, which sleeps in steps of up to 100 ms and would turn a
# queue of a few milliseconds into a wait of hundreds. Other processes still meet the
# busy timeout.
_SQLITE_WRITE_LOCK = RLock()


PRIVATE_DIR_MODE = 0o700
PRIVATE_FILE_MODE = 0o600
SQLITE_COMPANIONS = ("-wal", "-shm", "-journal")


def is_sqlite(url: str) -> bool:
    return make_url(url).get_backend_name() == "sqlite"


def private_dir(path: Path) -> None:
    """``path`` and any missing parents created 0700 (mkdir's mode is masked by the umask
    and not given to parents, hence the chmod); an existing folder is left as it is."""
    missing = [p for p in (path, *path.parents) if not p.exists()]
    path.mkdir(parents=True, exist_ok=True)
    for created in missing:
        created.chmod(PRIVATE_DIR_MODE)


def private_file(path: Path) -> None:
    """Create ``path`` empty with mode 0600 unless it exists (then tighten it): created so
    from the start, it is never readable by others, not even for a moment."""
    try:
        os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, PRIVATE_FILE_MODE))
    except FileExistsError:
        make_private(path, PRIVATE_FILE_MODE)
    except OSError:
        # Not creatable here (a read-only folder, say): SQLite says so when it connects,
        # where the health check reports it, as it did before.
        pass


def make_private(path: Path, mode: int) -> None:
    """Take away group and other permissions from a file (``mode`` 0600) or folder (0700)
    the server owns; anything else, or something that has gone, is left as it is."""
    try:
        info = path.stat()
    except OSError:
        return
    kind = stat.S_ISDIR if mode == PRIVATE_DIR_MODE else stat.S_ISREG
    current = stat.S_IMODE(info.st_mode)
    if kind(info.st_mode) and info.st_uid == os.getuid() and current & 0o077:
        with suppress(OSError):
            path.chmod(current & mode)


def _sqlite_file(url: str) -> Path | None:
    database = make_url(url).database
    if not database or database == ":memory:" or database.startswith("file:"):
        return None
    return Path(database)


def build_engine(url: str) -> Engine:
    if is_sqlite(url):
        database = _sqlite_file(url)
        if database is not None:
            private_dir(database.parent)
            # SQLite gives its -wal and -shm files the database file's mode.
            private_file(database)
        engine = create_engine(
            url,
            connect_args={"timeout": SQLITE_BUSY_TIMEOUT_MS / 1000, "check_same_thread": False},
            # More connections than the thread pool has threads (40), so that a request
            # in a thread never waits for a connection another request holds.
            pool_size=50,
            max_overflow=10,
        )

        @event.listens_for(engine, "connect")
        def _sqlite_pragmas(dbapi_connection, _record):
            # pysqlite's own transaction handling would delay BEGIN; we issue it ourselves
            # so that a write transaction can take the lock up front (BEGIN IMMEDIATE).
            dbapi_connection.isolation_level = None
            if database is not None:
                # A file from before (or one SQLite made while it was looser) is tightened.
                for suffix in ("", *SQLITE_COMPANIONS):
                    make_private(database.with_name(database.name + suffix), PRIVATE_FILE_MODE)
            cursor = dbapi_connection.cursor()
            cursor.execute("PRAGMA journal_mode=WAL")
            cursor.execute(f"PRAGMA busy_timeout={SQLITE_BUSY_TIMEOUT_MS}")
            cursor.execute("PRAGMA foreign_keys=ON")
            cursor.execute("PRAGMA synchronous=NORMAL")
            cursor.close()

        @event.listens_for(engine, "begin")
        def _sqlite_begin(connection):
            # A Connection's write transaction asks for IMMEDIATE through its info (one
            # dict lookup); a Session's through its execution options.
            mode = connection.info.pop(_BEGIN_MODE, None) or connection.get_execution_options().get(
                "sqlite_begin", "DEFERRED"
            )
            if mode == "NONE":
                # Reads outside a transaction (see AUTOCOMMIT_READS): each statement is
                # its own, and SQLite ignores the commit or rollback that follows.
                return
            # Straight to the driver: BEGIN has no result, and this runs on every request.
            connection.connection.driver_connection.execute(f"BEGIN {mode}")

        return engine
    return create_engine(url, pool_size=10, max_overflow=20, pool_pre_ping=True)


@lru_cache
def get_engine(url: str) -> Engine:
    return build_engine(url)


@lru_cache
def get_sessionmaker(url: str) -> sessionmaker[Session]:
    return sessionmaker(bind=get_engine(url), expire_on_commit=False)


_BEGIN_MODE = "calib_sqlite_begin"
# Execution options of a connection whose reads need no snapshot of their own (the
# participant API's: an answer re-checks what it read when it takes the write lock).
# On SQLite they run without BEGIN, which spares each request a transaction; a write
# transaction on the connection still begins IMMEDIATE. Elsewhere they change nothing.
AUTOCOMMIT_READS = {"sqlite_begin": "NONE"}
_database_keys: WeakKeyDictionary[Engine, str] = WeakKeyDictionary()


def database_key(db: Session | Connection | Engine) -> str:
    """The database a session, connection or engine works on, as a string to key caches
    by: the same for an engine and the engines its ``execution_options`` derive from it
    (rendering an engine's URL costs more than a dictionary lookup, and this runs on
    every participant request)."""
    if isinstance(db, Engine):
        engine = db
    else:
        engine = db.engine if isinstance(db, Connection) else db.get_bind().engine
    key = _database_keys.get(engine)
    if key is None:
        key = _database_keys[engine] = str(engine.url)
    return key


@contextmanager
def write_transaction(session: Session) -> Iterator[Session]:
    """Run the block in a transaction that holds the write lock from its first statement.

    On SQLite this is ``BEGIN IMMEDIATE``, so two writers never both read the state
    they are about to change (say, the last free slot of a condition); on PostgreSQL
    the caller takes row locks (``SELECT ... FOR UPDATE``). Any transaction the
    session had open (reads done so far) is committed first, since its snapshot
    must not be the one that decides. Commits on success, rolls back on error.
    """
    if session.in_transaction():
        session.commit()
    if session.get_bind().dialect.name != "sqlite":
        with _committed(session):
            yield session
        return
    with _SQLITE_WRITE_LOCK:
        session.connection(execution_options={"sqlite_begin": "IMMEDIATE"})
        with _committed(session):
            yield session


@contextmanager
def _committed(session: Session) -> Iterator[None]:
    try:
        yield
        session.commit()
    except BaseException:
        session.rollback()
        raise


@contextmanager
def connection_write_transaction(conn: Connection) -> Iterator[Connection]:
    """:func:`write_transaction` for a Core connection (the participant API's requests):
    the same lock up front, without the ORM session's unit of work around it. What the
    block hands to :func:`after_commit` runs once it has committed."""
    if conn.in_transaction():
        conn.commit()
    jobs: list[AfterCommit] = []
    conn.info[_AFTER_COMMIT] = jobs
    try:
        if conn.dialect.name != "sqlite":
            with conn.begin():
                yield conn
        else:
            with _SQLITE_WRITE_LOCK:
                conn.info[_BEGIN_MODE] = "IMMEDIATE"
                try:
                    transaction = conn.begin()
                finally:
                    conn.info.pop(_BEGIN_MODE, None)
                with transaction:
                    yield conn
    finally:
        # (The connection's info outlives this checkout: nothing is left in it.)
        conn.info.pop(_AFTER_COMMIT, None)
    _run(jobs)


# -- work after the commit -------------------------------------------------------------------
# What a transaction decides may call for work outside the database (closing recruitment
# expires the MTurk HITs): the work is noted in the transaction and handed on once it has
# committed, never when it rolls back, as a worker's job is enqueued only after the commit
# of the request that asks for it. A job here is quick (it hands the work to the app's
# background worker, app.runtime.Background), and runs in the thread that committed.

_AFTER_COMMIT = "calib_after_commit"
AfterCommit = Callable[[], None]


def after_commit(db: Session | Connection, job: AfterCommit) -> None:
    """Run ``job`` once ``db``'s open transaction has committed; never if it rolls back.
    A Session's transaction is any (the ORM's own or :func:`write_transaction`'s); a Core
    connection's is :func:`connection_write_transaction`'s."""
    if isinstance(db, Session):
        if not db.in_transaction():
            db.connection()  # begun now, so that its rollback drops the job too
        jobs = db.info.get(_AFTER_COMMIT)
        if jobs is None:
            jobs = db.info[_AFTER_COMMIT] = []
            event.listen(db, "after_commit", _session_committed)
            event.listen(db, "after_transaction_end", _session_transaction_ended)
        jobs.append(job)
        return
    jobs = db.info.get(_AFTER_COMMIT)
    if jobs is None:
        raise RuntimeError("after_commit on a connection outside connection_write_transaction")
    jobs.append(job)


def _session_committed(session: Session) -> None:
    if session.in_nested_transaction():  # a savepoint's: the transaction goes on
        return
    jobs = session.info[_AFTER_COMMIT]
    ready, jobs[:] = list(jobs), []
    _run(ready)


def _session_transaction_ended(session: Session, transaction: SessionTransaction) -> None:
    if transaction.parent is None:  # the outermost ended without a commit: rolled back
        session.info[_AFTER_COMMIT].clear()


def _run(jobs: list[AfterCommit]) -> None:
    for job in jobs:
        try:
            job()
        except Exception:  # the commit is done: a job's failure is the job's, logged
            logging.getLogger("calib.db").exception("work after a commit failed")
