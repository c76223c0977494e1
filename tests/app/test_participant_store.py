"""The participant store reads and writes the same whichever way its statements run: on
the driver (app.prepared, what the server uses) or through Connection.execute (what
benchmarks/load.py compares it with), on both databases."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from typing import Any

import pytest
from sqlalchemy import select

from app.db import AUTOCOMMIT_READS, connection_write_transaction, get_engine
from app.models import Event, Participant
from app.services.participant.participant_store import STATEMENTS_OPTION, ParticipantStore
from tests.app.admin_factory import add_participant


def _everything(store: ParticipantStore, participant_id: int) -> dict[str, Any]:
    return {
        "attempts": store.instruction_attempts(participant_id),
        "views": sorted(store.views(participant_id, "A")),
        "viewed": store.viewed(participant_id, "A"),
        "moves": store.moves(participant_id, "A"),
        "estimates": store.selected_estimates(participant_id, "A"),
        "latest_probe": store.latest_probe(participant_id, "A"),
        "probes": store.probes(participant_id, "A"),
        "ratings": store.ratings(participant_id, "A"),
        "demographics": store.demographics(participant_id),
        "client_events": store.count_events(participant_id, ["page_hidden", "error_shown"]),
        "planned": sorted(store.planned_demos(participant_id, "A")),
    }


@pytest.mark.parametrize("statements", ["prepared", "core"])
def test_what_the_store_writes_it_reads_back_either_way(
    world: dict[str, Any], statements: str
) -> None:
    participant = add_participant(world["session"], world["set"], status="active")
    world["session"].commit()
    engine = get_engine(world["settings"].resolved_database_url).execution_options(
        **AUTOCOMMIT_READS, **{STATEMENTS_OPTION: statements}
    )
    now = datetime.now(UTC).replace(microsecond=0)
    pid = participant.id
    with engine.connect() as db:
        store = ParticipantStore(db)
        assert _everything(store, pid) == {
            "attempts": 0,
            "views": [],
            "viewed": set(),
            "moves": [],
            "estimates": set(),
            "latest_probe": None,
            "probes": {},
            "ratings": {},
            "demographics": None,
            "client_events": 0,
            "planned": [],
        }
        state = store.by_token_hash(participant.token_hash)
        assert state is not None and state.id == pid
        found = store.by_worker("live", participant.worker_key)
        assert found is not None and found[1:] == (participant.assignment_id, state_hash(db, pid))
        assert found[0] == state
        with connection_write_transaction(db):
            store.claim(state, now)
            row = dict(participant_id=pid, created_at=now)
            store.insert(
                "instruction_attempt", {**row, "answers": {}, "passed": False, "wrong": []}
            )
            store.insert(
                "demo_view",
                *(
                    {**row, "robot": "A", "demo_index": i, "duration_ms": 9.5, "complete": i != 1}
                    for i in range(3)
                ),
            )
            store.insert(
                "game_move",
                {**row, "robot": "A", "round": 2, "human_object": "x2", "robot_object": "y2"},
                {**row, "robot": "A", "round": 1, "human_object": "x1", "robot_object": "y1"},
            )
            for name in ("estimate", "probe"):
                probe = {"probe": 1} if name == "probe" else {}
                store.insert(
                    name,  # type: ignore[arg-type]
                    *(
                        {**row, **probe, "robot": "A", "query_index": i, "selected": i < 2}
                        for i in range(4)
                    ),
                )
            store.insert(
                "probe",
                *(
                    {**row, "probe": 2, "robot": "A", "query_index": i, "selected": i == 3}
                    for i in range(4)
                ),
            )
            store.insert("rating", {**row, "robot": "A", "item": "trust", "value": 4})
            store.insert("demographics", {**row, "age": None, "gender": "x", "feedback": "ü"})
            # Columns left out take their defaults (data={}, created_at=now).
            store.insert("event", {"participant_id": pid, "kind": "page_hidden"})
            store.insert(
                "planned_demo",
                {**row, "robot": "A", "demo_index": 1, "status": "pending", "attempts": 1},
            )
            store.free_slot(pid, "SCREENED-OUT")
            state.step_index += 1
            store.save(state)
        assert _everything(store, pid) == {
            "attempts": 1,
            "views": [(0, True), (1, False), (2, True)],
            "viewed": {0, 2},
            "moves": [("x1", "y1"), ("x2", "y2")],
            "estimates": {0, 1},
            "latest_probe": (2, {3}),
            "probes": {1: {0, 1}, 2: {3}},
            "ratings": {"trust": 4},
            "demographics": (None, "x", "ü"),
            "client_events": 1,
            "planned": [1],
        }
        event = db.execute(
            select(Event.data, Event.created_at).where(
                Event.participant_id == pid, Event.kind == "page_hidden"
            )
        )
        data, created_at = event.one()
        assert data == {} and abs(created_at - datetime.now(UTC)) < timedelta(minutes=1)
        planned = store.planned_demo(pid, "A", 1)
        assert planned is not None and planned.status == "pending"
        with connection_write_transaction(db):
            store.retake_planned(planned.id, now + timedelta(seconds=1))
            store.resolve_planned(pid, "A", 1, {"status": "fallback", "reason": "test"})
        planned = store.planned_demo(pid, "A", 1)
        assert planned is not None and (planned.status, planned.attempts) == ("fallback", 2)
        stored = db.execute(
            select(Participant.step_index, Participant.last_seen_at, Participant.slot_freed).where(
                Participant.id == pid
            )
        ).one()
        assert tuple(stored) == (state.step_index, now, "SCREENED-OUT")
        db.rollback()


def state_hash(db: Any, participant_id: int) -> str:
    return str(
        db.execute(select(Participant.token_hash).where(Participant.id == participant_id)).scalar()
    )
