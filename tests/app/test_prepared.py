"""app.prepared runs statements on the driver: what it writes, SQLAlchemy reads back
unchanged, and what SQLAlchemy wrote, it reads as SQLAlchemy would (both databases)."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta, timezone
from typing import Any

import pytest
from sqlalchemy import Connection, bindparam, insert, select, update

from app.db import connection_write_transaction, get_engine
from app.models import DemoView, Event, Participant
from app.prepared import Prepared
from app.services.participant.participant_state import COLUMNS
from app.services.participant.participant_store import ParticipantStore
from tests.app.admin_factory import add_participant

_EVENTS = Prepared(
    select(Event.participant_id, Event.kind, Event.robot, Event.data, Event.created_at)
    .where(Event.participant_id == bindparam("participant_id"), Event.kind == "probe-test")
    .order_by(Event.id)
)
_INSERT_EVENT = Prepared(insert(Event).inline())
_INSERT_VIEW = Prepared(insert(DemoView).inline())


def _connect(world: dict[str, Any]) -> Connection:
    return get_engine(world["settings"].resolved_database_url).connect()


def test_rows_written_on_the_driver_read_back_the_same_through_sqlalchemy(
    world: dict[str, Any],
) -> None:
    participant = add_participant(world["session"], world["set"])
    world["session"].commit()
    # A moment in another zone: stored in UTC, read back aware and equal.
    moment = datetime(2026, 3, 1, 9, 30, 15, 123456, tzinfo=timezone(timedelta(hours=-5)))
    data = {"nested": [1, 2.5, "ü"], "flag": True}
    with _connect(world) as db:
        with connection_write_transaction(db):
            _INSERT_EVENT.insert(
                db,
                [
                    dict(
                        participant_id=participant.id,
                        kind="probe-test",
                        robot="A",
                        data=data,
                        created_at=moment,
                    ),
                    dict(
                        participant_id=participant.id,
                        kind="probe-test",
                        robot=None,
                        data={},
                        created_at=moment + timedelta(seconds=1),
                    ),
                ],
            )
            # Columns left out get their model defaults: data={} and created_at=now.
            _INSERT_EVENT.insert(db, [dict(participant_id=participant.id, kind="probe-test")])
            _INSERT_VIEW.insert(
                db,
                [
                    dict(
                        participant_id=participant.id,
                        robot="B",
                        demo_index=2,
                        duration_ms=1234.5,
                        complete=True,
                        created_at=moment,
                    )
                ],
            )
        through_sqlalchemy = db.execute(
            select(Event.robot, Event.data, Event.created_at)
            .where(Event.participant_id == participant.id, Event.kind == "probe-test")
            .order_by(Event.id)
        ).all()
        view = db.execute(
            select(
                DemoView.demo_index, DemoView.duration_ms, DemoView.complete, DemoView.created_at
            ).where(DemoView.participant_id == participant.id)
        ).one()
        on_the_driver = _EVENTS.all(db, {"participant_id": participant.id})
    assert [tuple(r) for r in through_sqlalchemy[:2]] == [
        ("A", data, moment.astimezone(UTC)),
        (None, {}, moment.astimezone(UTC) + timedelta(seconds=1)),
    ]
    default_row = through_sqlalchemy[2]
    assert default_row.robot is None and default_row.data == {}
    assert abs(default_row.created_at - datetime.now(UTC)) < timedelta(minutes=1)
    assert tuple(view) == (2, 1234.5, True, moment.astimezone(UTC))
    # The same rows read on the driver: the same values and types (aware UTC, dict, None).
    assert [row[1:] for row in on_the_driver] == [
        ("probe-test", "A", data, moment.astimezone(UTC)),
        ("probe-test", None, {}, moment.astimezone(UTC) + timedelta(seconds=1)),
        ("probe-test", None, {}, default_row.created_at),
    ]
    assert on_the_driver[0][4].tzinfo is not None


def test_the_participant_as_the_api_reads_it_is_the_stored_row(world: dict[str, Any]) -> None:
    participant = add_participant(world["session"], world["set"], status="active")
    world["session"].commit()
    with _connect(world) as db:
        state = ParticipantStore(db).by_token_hash(participant.token_hash)
        assert state is not None
        stored = db.execute(
            select(*(Participant.__table__.c[name] for name in COLUMNS)).where(
                Participant.id == participant.id
            )
        ).one()
        assert tuple(getattr(state, name) for name in COLUMNS) == tuple(stored)
        assert isinstance(state.robot_order, list) and state.last_seen_at.tzinfo is not None
        assert ParticipantStore(db).by_token_hash("0" * 64) is None

        # The claim matches the row as read (its WHERE compares the stored moments), and
        # a save writes back exactly the changed fields.
        now = state.last_seen_at + timedelta(seconds=5)
        with connection_write_transaction(db):
            ParticipantStore(db).claim(state, now)
            state.step_index += 1
            ParticipantStore(db).save(state)
        row = db.execute(
            select(Participant.last_seen_at, Participant.step_index).where(
                Participant.id == participant.id
            )
        ).one()
        assert tuple(row) == (now, stored.step_index + 1)

        # Another writer changed the row since: the claim reads it again, under the lock.
        db.execute(
            update(Participant).where(Participant.id == participant.id).values(status="abandoned")
        )
        db.commit()
        with connection_write_transaction(db):
            ParticipantStore(db).claim(state, now + timedelta(seconds=1))
        assert state.status == "abandoned" and state.last_seen_at == now


def test_a_statement_it_cannot_run_as_compiled_is_refused(world: dict[str, Any]) -> None:
    expanding = Prepared(select(Event.id).where(Event.kind.in_(bindparam("kinds", expanding=True))))
    with _connect(world) as db, pytest.raises(TypeError, match="cannot run as compiled"):
        expanding.all(db, {"kinds": ["a", "b"]})
    with pytest.raises(TypeError, match="only an INSERT"):
        _EVENTS.compiled(get_engine(world["settings"].resolved_database_url).dialect, ("kind",))


def _driver_in_transaction(db: Connection) -> bool:
    driver = db.connection.dbapi_connection
    if db.dialect.name == "sqlite":
        return bool(driver.in_transaction)  # type: ignore[union-attr]
    import psycopg

    status = driver.info.transaction_status  # type: ignore[union-attr]
    return bool(status != psycopg.pq.TransactionStatus.IDLE)


def test_a_read_on_the_driver_leaves_no_transaction_the_connection_does_not_know(
    world: dict[str, Any],
) -> None:
    """Where the driver opens a transaction with a read (psycopg), the Connection knows of
    it, so that its commit (as the live planner's wait does before it awaits) ends it; the
    SQLite connections read outside any transaction."""
    participant = add_participant(world["session"], world["set"])
    world["session"].commit()
    engine = get_engine(world["settings"].resolved_database_url)
    with engine.execution_options(sqlite_begin="NONE").connect() as db:
        assert ParticipantStore(db).by_token_hash(participant.token_hash) is not None
        assert db.in_transaction() == _driver_in_transaction(db)
        if db.in_transaction():
            db.commit()
        assert not _driver_in_transaction(db)
