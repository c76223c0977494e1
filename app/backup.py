"""A consistent copy of the SQLite database while the server is using it.

SQLite's online backup API copies the database page by page and restarts when a
writer changes a page it already copied, so the copy is one committed state even
while participants keep answering. WAL content that is committed is included.

A copy holds what the database holds: it is written 0600, in a folder created 0700.
"""

from __future__ import annotations

import sqlite3
from datetime import UTC, datetime
from pathlib import Path

from sqlalchemy.engine import make_url

from app.db import private_dir, private_file


class BackupError(RuntimeError):
    pass


def default_backup_path(var_dir: Path) -> Path:
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    return var_dir / "backups" / f"calib-{stamp}.sqlite3"


def backup_sqlite(database_url: str, destination: Path) -> dict[str, int | str]:
    """Copy the SQLite database at ``database_url`` to ``destination``; returns a summary."""
    url = make_url(database_url)
    if url.get_backend_name() != "sqlite":
        raise BackupError(
            "python -m app backup copies SQLite databases; for PostgreSQL use "
            "pg_dump --format=custom (see docs/deploy.md)"
        )
    source_path = Path(url.database or "")
    if not source_path.is_file():
        raise BackupError(f"no SQLite database at {source_path}")
    if destination.exists():
        raise BackupError(f"{destination} exists already; choose a new file")
    private_dir(destination.parent)
    partial = destination.with_name(destination.name + ".partial")
    partial.unlink(missing_ok=True)
    private_file(partial)  # 0600 before the first page is copied; its journal follows
    source = sqlite3.connect(f"file:{source_path}?mode=ro", uri=True, timeout=30)
    target = sqlite3.connect(partial)
    try:
        # pages=-1 copies in one step under a read lock: consistent and fast for our sizes.
        source.backup(target, pages=-1)
        check = target.execute("PRAGMA integrity_check").fetchone()[0]
        if check != "ok":
            raise BackupError(f"the copy failed SQLite's integrity check: {check}")
        target.execute("PRAGMA journal_mode=DELETE")
        tables = [
            row[0]
            for row in target.execute(
                "SELECT name FROM sqlite_master WHERE type='table' ORDER BY name"
            )
        ]
        participants = (
            target.execute("SELECT count(*) FROM participant").fetchone()[0]
            if "participant" in tables
            else 0
        )
    finally:
        target.close()
        source.close()
    partial.rename(destination)
    return {"path": str(destination), "tables": len(tables), "participants": participants}
