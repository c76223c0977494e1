"""What an app owns (app/runtime.py) and the work handed on after a commit (app.db.after_commit)."""

from __future__ import annotations

import os
import threading
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Engine, text
from sqlalchemy.orm import Session

from app.db import after_commit, build_engine, connection_write_transaction, write_transaction
from app.main import create_app
from app.runtime import Background, runtime_of


@pytest.fixture
def engine(database_url: str) -> Any:
    engine = build_engine(database_url)
    with engine.connect() as conn, connection_write_transaction(conn):
        conn.execute(text("CREATE TABLE IF NOT EXISTS t (x INTEGER)"))
    yield engine
    engine.dispose()


def test_a_sessions_work_runs_after_its_commit_and_never_after_a_rollback(engine: Engine) -> None:
    ran: list[str] = []
    with Session(engine) as session:
        with write_transaction(session):
            session.execute(text("INSERT INTO t VALUES (1)"))
            after_commit(session, lambda: ran.append("committed"))
            assert ran == []
        assert ran == ["committed"]
        with pytest.raises(ValueError), write_transaction(session):
            after_commit(session, lambda: ran.append("rolled back"))
            raise ValueError
        # A later commit does not run what the rolled-back transaction asked for.
        session.execute(text("SELECT 1"))
        session.commit()
        assert ran == ["committed"]
        # A savepoint's commit is not the transaction's.
        with write_transaction(session):
            after_commit(session, lambda: ran.append("outer"))
            with session.begin_nested():
                session.execute(text("INSERT INTO t VALUES (2)"))
            assert ran == ["committed"]
        assert ran == ["committed", "outer"]
        # The ORM's own transaction, rolled back.
        session.execute(text("INSERT INTO t VALUES (3)"))
        after_commit(session, lambda: ran.append("rolled back"))
        session.rollback()
        session.execute(text("SELECT 1"))
        session.commit()
    assert ran == ["committed", "outer"]


def test_a_connections_work_runs_after_its_write_transaction_commits(engine: Engine) -> None:
    ran: list[str] = []
    with engine.connect() as conn:
        with connection_write_transaction(conn):
            conn.execute(text("INSERT INTO t VALUES (1)"))
            after_commit(conn, lambda: ran.append("committed"))
            assert ran == []
        assert ran == ["committed"]
        with pytest.raises(ValueError), connection_write_transaction(conn):
            after_commit(conn, lambda: ran.append("rolled back"))
            raise ValueError
        with connection_write_transaction(conn):
            pass
        assert ran == ["committed"]
        # Outside a write transaction there is no commit to wait for: refused.
        with pytest.raises(RuntimeError):
            after_commit(conn, lambda: ran.append("never"))
    assert ran == ["committed"]


def test_a_failing_job_never_fails_the_commit(engine: Engine) -> None:
    def fails() -> None:
        raise RuntimeError("boom")

    ran: list[str] = []
    with engine.connect() as conn:
        with connection_write_transaction(conn):
            after_commit(conn, fails)
            after_commit(conn, lambda: ran.append("next"))
        assert conn.execute(text("SELECT 1")).scalar() == 1
    assert ran == ["next"]


def test_the_background_worker_waits_and_stops() -> None:
    background = Background()
    release = threading.Event()
    done: list[int] = []

    def job(n: int) -> None:
        release.wait(5)
        done.append(n)

    background.submit(job, 1)
    background.submit(job, 2)
    release.set()
    background.wait()
    assert done == [1, 2]
    background.close()
    background.submit(job, 3)  # after the app's end: not run
    background.wait()
    assert done == [1, 2]


def test_each_app_owns_its_runtime(world: dict[str, Any]) -> None:
    first, second = create_app(world["settings"]), create_app(world["settings"])
    one, two = first.state.runtime, second.state.runtime
    assert one is not two and one.planning is not two.planning
    assert one.background is not two.background
    with first.state.sessionmaker() as session:
        assert runtime_of(session) is one
    with second.state.participant_engine.connect() as conn:
        assert runtime_of(conn) is two
    # A session of no app has none.
    with Session(first.state.engine) as session:
        assert runtime_of(session) is None
    with TestClient(first) as client:
        assert client.get("/healthz").status_code == 200
    # The app's end stopped its worker.
    assert one.background._closed  # noqa: SLF001


def test_the_planner_cache_is_passed_never_set_in_the_environment(
    tmp_path: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    from app.config import Settings
    from app.services.adaptive import live_planner

    monkeypatch.delenv("CALIB_CACHE_DIR", raising=False)
    assert Settings(var_dir=tmp_path).resolved_cache_dir == tmp_path / "cache" / "planner"
    assert Settings(var_dir=tmp_path, cache_dir=tmp_path / "c").resolved_cache_dir == (
        tmp_path / "c"
    )
    # A solver process is given the server's cache by its initializer.
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        monkeypatch.setenv(name, "1")
    monkeypatch.setattr(live_planner, "_CACHE_DIR", None)
    monkeypatch.setattr(live_planner, "_BARRIER", None)
    live_planner.initialize(str(tmp_path / "solver-cache"), [])
    assert live_planner.cache_directory() == tmp_path / "solver-cache"
    assert "CALIB_CACHE_DIR" not in os.environ
