"""The SQLite database and its backups are the server's user's alone: folders the server
creates are 0700, the database, its -wal and -shm files and every backup 0600, whatever
the umask lets other users read."""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import text

from app.backup import backup_sqlite
from app.config import Settings
from app.db import build_engine
from app.main import create_app
from app.migrate import upgrade
from tests.app.admin_factory import AUTH, STRONG


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.fixture(autouse=True)
def _permissive_umask() -> Iterator[None]:
    """The usual umask (022): without care, new files would be world-readable."""
    previous = os.umask(0o022)
    yield
    os.umask(previous)


def test_the_database_and_its_folder_are_private(tmp_path: Path) -> None:
    var = tmp_path / "fresh" / "var"
    database = var / "calib.sqlite3"
    url = f"sqlite:///{database.as_posix()}"
    upgrade(url)
    assert mode(var) == 0o700 and mode(var.parent) == 0o700
    assert mode(database) == 0o600
    engine = build_engine(url)
    try:
        with engine.begin() as connection:
            connection.execute(
                text(
                    "INSERT INTO event (kind, data, created_at) "
                    "VALUES ('tick', '{}', CURRENT_TIMESTAMP)"
                )
            )
        with engine.connect() as connection:
            connection.execute(text("SELECT count(*) FROM event")).scalar_one()
            wal, shm = Path(f"{database}-wal"), Path(f"{database}-shm")
            assert wal.exists() and shm.exists()
            assert mode(wal) == 0o600 and mode(shm) == 0o600
    finally:
        engine.dispose()


def test_the_server_tightens_what_it_owns(tmp_path: Path) -> None:
    # A database and var folder from before, readable by everyone.
    var = tmp_path / "var"
    var.mkdir(mode=0o755)
    var.chmod(0o755)
    database = var / "calib.sqlite3"
    url = f"sqlite:///{database.as_posix()}"
    upgrade(url)
    database.chmod(0o644)
    settings = Settings(database_url=url, var_dir=var, **STRONG)
    with TestClient(create_app(settings)) as client:
        assert client.get("/api/admin/overview", headers=AUTH).status_code == 200
    assert mode(var) == 0o700
    assert mode(database) == 0o600
    wal = Path(f"{database}-wal")
    assert not wal.exists() or mode(wal) == 0o600


def test_backups_are_private(tmp_path: Path) -> None:
    url = f"sqlite:///{(tmp_path / 'live.sqlite3').as_posix()}"
    upgrade(url)
    destination = tmp_path / "backups" / "nightly" / "calib.sqlite3"
    summary = backup_sqlite(url, destination)
    assert summary["path"] == str(destination)
    assert mode(destination) == 0o600
    assert mode(destination.parent) == 0o700 and mode(destination.parent.parent) == 0o700
    # Into an existing folder of the researcher's choice: the folder is left as it was.
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o755)
    backup_sqlite(url, shared / "copy.sqlite3")
    assert mode(shared / "copy.sqlite3") == 0o600
    assert mode(shared) == 0o755
