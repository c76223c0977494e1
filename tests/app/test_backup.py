"""``python -m app backup``: a consistent SQLite copy while writers keep committing."""

from __future__ import annotations

import sqlite3
import threading
from pathlib import Path

import pytest
from sqlalchemy import func, select

from app.backup import BackupError, backup_sqlite
from app.db import build_engine
from app.migrate import upgrade
from app.models import Event


def test_backup_while_writing_is_a_committed_state(tmp_path: Path) -> None:
    url = f"sqlite:///{(tmp_path / 'live.sqlite3').as_posix()}"
    upgrade(url)
    engine = build_engine(url)
    stop = threading.Event()
    written: list[int] = []

    def writer() -> None:
        # Each transaction adds a pair of rows; a torn copy would hold an odd count.
        while not stop.is_set():
            with engine.begin() as connection:
                for half in (0, 1):
                    connection.execute(
                        Event.__table__.insert().values(kind="tick", data={"half": half})
                    )
            written.append(1)

    thread = threading.Thread(target=writer)
    thread.start()
    try:
        while len(written) < 50:
            stop.wait(0.01)
        summary = backup_sqlite(url, tmp_path / "copy.sqlite3")
        copies_at = len(written)
        while len(written) < copies_at + 20:
            stop.wait(0.01)
    finally:
        stop.set()
        thread.join()

    copy = sqlite3.connect(tmp_path / "copy.sqlite3")
    assert copy.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    copied = copy.execute("SELECT count(*) FROM event").fetchone()[0]
    copy.close()
    with engine.connect() as connection:
        total = connection.execute(select(func.count()).select_from(Event)).scalar_one()
    engine.dispose()
    assert copied % 2 == 0
    assert 100 <= copied < total
    assert summary["tables"] >= 10


def test_backup_refuses_to_overwrite_and_names_the_problem(tmp_path: Path) -> None:
    url = f"sqlite:///{(tmp_path / 'live.sqlite3').as_posix()}"
    upgrade(url)
    (tmp_path / "taken.sqlite3").write_text("keep me")
    with pytest.raises(BackupError, match="exists already"):
        backup_sqlite(url, tmp_path / "taken.sqlite3")
    assert (tmp_path / "taken.sqlite3").read_text() == "keep me"
    with pytest.raises(BackupError, match="no SQLite database"):
        backup_sqlite(f"sqlite:///{tmp_path}/missing.sqlite3", tmp_path / "x.sqlite3")
    with pytest.raises(BackupError, match="pg_dump"):
        backup_sqlite("postgresql+psycopg://u@localhost/db", tmp_path / "y.sqlite3")
