"""The participant path's database: every statement a participant's request runs on its
Core connection, behind one typed class.

A participant's requests (its arrival, each page's reads, each answer) work on a Core
:class:`~sqlalchemy.engine.Connection` of the participant engine (see
app.participant_deps), not on an ORM session; this module is the only one of that path
that names the tables, but for the queries the researcher's side shares on its ORM
sessions (assignment's counts of the conditions and draws, the abandonment sweep, the
closing of recruitment: app.services.participant.assignment). The services (answers, assignment,
adaptive) say what they want (the participant of a token, the claim of its row, an
answer's rows) and :class:`ParticipantStore` says how: with which statement, in which
transaction the caller opened (``connection_write_transaction``), and reading the
participant's row into a :class:`~app.services.participant.participant_state.ParticipantState`.

The participant's row is claimed in the write transaction without a second read (see
:meth:`ParticipantStore.claim`) and written back with only its changed fields
(:meth:`ParticipantStore.save`). An answer's rows are never read back as objects: they
are inserted at once (:meth:`ParticipantStore.insert`), without fetching their ids.

The statements run on the driver (:mod:`app.prepared`) unless the connection's execution
option :data:`STATEMENTS_OPTION` is ``"core"`` (``CALIB_PARTICIPANT_STATEMENTS=core``),
when the same statements go through ``Connection.execute``. That is kept to measure
whether app.prepared still pays. On SQLAlchemy 2.1.10, SQLite, one worker, the server's
CPU per participant (43 requests), runs alternating in one sitting on a 2-core machine
shared with other work (load averages 4.4 to 7.9)::

    CALIB_PARTICIPANT_STATEMENTS=prepared|core python benchmarks/load.py saturated \
        --participants 200 --concurrency 50 --stimuli BUNDLE
    prepared: 64.5, 62.2, 76.5, 67.7, 74.8 ms (mean 69.1)
    core:     95.1, 100.2, 116.7, 96.9, 106.2 ms (mean 103.0)

    CALIB_PARTICIPANT_STATEMENTS=prepared|core python benchmarks/load.py paced \
        --participants 200 --concurrency 100 --stimuli BUNDLE
    prepared: 108.4, 94.8, 120.0 ms (mean 107.7)
    core:     154.0, 137.3, 116.5 ms (mean 135.9)

Saturated, every run on the driver used less than every run through Connection.execute:
about a third less CPU per participant (34 ms). Paced runs are noisier: two pairs of
three showed the same (46 and 42 ms less), the third was even (3.5 ms more).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from datetime import datetime
from functools import lru_cache
from typing import Any, Literal, get_args

from sqlalchemy import Connection, Executable, Row, Table, bindparam, func, insert, select, update

from app.models import (
    Base,
    Deletion,
    Demographics,
    DemoView,
    Estimate,
    Event,
    GameMove,
    InstructionAttempt,
    Participant,
    PlannedDemo,
    Probe,
    Rating,
    Study,
)
from app.prepared import Prepared
from app.services.participant.participant_state import CHANGED_BY_OTHERS, COLUMNS, ParticipantState
from app.vocabulary import STUDY_ID

_PARTICIPANT: Table = Participant.__table__  # type: ignore[assignment]
_PLANNED: Table = PlannedDemo.__table__  # type: ignore[assignment]

# The execution option of a connection whose statements run through SQLAlchemy's own
# Connection.execute ("core") rather than on the driver ("prepared", the default; see
# the module's text and Settings.participant_statements).
STATEMENTS_OPTION = "calib_participant_statements"


class _Statement:
    """A Core statement, and its :class:`Prepared` form (compiled on first use)."""

    __slots__ = ("core", "prepared")

    def __init__(self, statement: Executable) -> None:
        self.core = statement
        self.prepared = Prepared(statement)  # type: ignore[arg-type]


# -- the participant's row --------------------------------------------------------------------

_SELECT = select(*(_PARTICIPANT.c[name] for name in COLUMNS))
_BY_TOKEN_HASH = _Statement(_SELECT.where(_PARTICIPANT.c.token_hash == bindparam("token_hash")))
_LOCKED = _Statement(
    _SELECT.where(_PARTICIPANT.c.id == bindparam("participant_id")).with_for_update()
)
_CLAIM = _Statement(
    update(_PARTICIPANT)
    .where(
        _PARTICIPANT.c.id == bindparam("participant_id"),
        *(_PARTICIPANT.c[name] == bindparam(f"read_{name}") for name in CHANGED_BY_OTHERS),
    )
    .values(last_seen_at=bindparam("seen_at"))
)
# A returning worker's run: the participant's columns, and what a resume checks.
_BY_WORKER = _Statement(
    select(
        *(_PARTICIPANT.c[name] for name in COLUMNS),
        Participant.assignment_id,
        Participant.token_hash,
    ).where(
        Participant.mode == bindparam("mode"), Participant.worker_key == bindparam("worker_key")
    )
)
_INSERT_PARTICIPANT = insert(Participant).returning(Participant.id)
_STUDY_FOR_ARRIVAL = (
    select(Study.stimulus_set_id, Study.recruitment_open, Study.target_per_condition, Study.config)
    .where(Study.id == STUDY_ID)
    .with_for_update()
)
_SCREENED_OUT = _Statement(
    update(Participant)
    .where(Participant.id == bindparam("participant_id"), Participant.slot_freed.is_(None))
    .values(slot_freed=bindparam("slot_freed"))
)


@lru_cache(maxsize=256)
def _update(columns: frozenset[str]) -> _Statement:
    """The UPDATE of these columns, built once per set of columns (an answer changes one
    of a handful of sets) so that its compiled form is reused."""
    return _Statement(
        update(_PARTICIPANT)
        .where(_PARTICIPANT.c.id == bindparam("participant_id"))
        .values({name: bindparam(f"new_{name}") for name in sorted(columns)})
    )


# -- the answers' rows --------------------------------------------------------------------------


# The tables of a participant's answers and events, by name.
AnswerTable = Literal[
    "demo_view",
    "demographics",
    "estimate",
    "event",
    "game_move",
    "instruction_attempt",
    "planned_demo",
    "probe",
    "rating",
]
_MODELS: dict[str, type[Base]] = {
    "demo_view": DemoView,
    "demographics": Demographics,
    "estimate": Estimate,
    "event": Event,
    "game_move": GameMove,
    "instruction_attempt": InstructionAttempt,
    "planned_demo": PlannedDemo,
    "probe": Probe,
    "rating": Rating,
}
assert set(_MODELS) == set(get_args(AnswerTable))
# One INSERT per table (inline: the new rows' ids are not fetched).
_INSERTS = {
    name: _Statement(insert(model.__table__).inline())  # type: ignore[arg-type]
    for name, model in _MODELS.items()
}


def _of(model: Any, robot: bool = True) -> Any:
    """The WHERE of a participant's rows (of one robot) in a table of answers."""
    where = [model.participant_id == bindparam("participant_id")]
    if robot:
        where.append(model.robot == bindparam("robot"))
    return where


_ATTEMPTS = _Statement(
    select(func.count()).select_from(InstructionAttempt).where(*_of(InstructionAttempt, False))
)
_VIEWED = _Statement(select(DemoView.demo_index).where(*_of(DemoView), DemoView.complete.is_(True)))
_VIEWS = _Statement(select(DemoView.demo_index, DemoView.complete).where(*_of(DemoView)))
_MOVES = _Statement(
    select(GameMove.human_object, GameMove.robot_object)
    .where(*_of(GameMove))
    .order_by(GameMove.round)
)
_SELECTED_ESTIMATES = _Statement(
    select(Estimate.query_index).where(*_of(Estimate), Estimate.selected.is_(True))
)
_LATEST_PROBE = _Statement(
    select(Probe.probe, Probe.query_index, Probe.selected)
    .where(*_of(Probe))
    .order_by(Probe.probe.desc())
)
_PROBES = _Statement(
    select(Probe.probe, Probe.query_index, Probe.selected)
    .where(*_of(Probe))
    .order_by(Probe.probe, Probe.query_index)
)
_RATINGS = _Statement(select(Rating.item, Rating.value).where(*_of(Rating)))
_DEMOGRAPHICS = _Statement(
    select(Demographics.age, Demographics.gender, Demographics.feedback).where(
        *_of(Demographics, False)
    )
)
_COUNT_EVENTS = (
    select(func.count())
    .select_from(Event)
    .where(*_of(Event, False), Event.kind.in_(bindparam("kinds", expanding=True)))
)

# -- the adaptive condition's planned demonstrations ------------------------------------------

_PLANNED_ROWS = select(PlannedDemo).where(*_of(PlannedDemo)).order_by(PlannedDemo.demo_index)
_PLANNED_ROW = select(PlannedDemo).where(
    *_of(PlannedDemo), PlannedDemo.demo_index == bindparam("demo_index")
)


class ParticipantStore:
    """The participant path's reads and writes on one Core connection. Writes run in the
    transaction the caller holds (``connection_write_transaction``); reads run wherever
    they are called (on SQLite, outside any transaction: see app.db)."""

    __slots__ = ("db", "_prepared")

    def __init__(self, db: Connection) -> None:
        self.db = db
        self._prepared = db.get_execution_options().get(STATEMENTS_OPTION) != "core"

    # -- running a statement, on the driver or through Connection.execute ----------------

    def _first(self, s: _Statement, params: Mapping[str, Any]) -> Sequence[Any] | None:
        if self._prepared:
            return s.prepared.first(self.db, params)
        return self.db.execute(s.core, params).first()

    def _all(self, s: _Statement, params: Mapping[str, Any]) -> Sequence[Sequence[Any]]:
        if self._prepared:
            return s.prepared.all(self.db, params)
        return self.db.execute(s.core, params).all()

    def _scalar(self, s: _Statement, params: Mapping[str, Any]) -> Any:
        if self._prepared:
            return s.prepared.scalar(self.db, params)
        return self.db.execute(s.core, params).scalar()

    def _execute(self, s: _Statement, params: Mapping[str, Any]) -> int:
        """Run it; how many rows it changed (a claim checks that)."""
        if self._prepared:
            return s.prepared.execute(self.db, params)
        return int(self.db.execute(s.core, params).rowcount)

    # -- the participant -----------------------------------------------------------------

    def by_token_hash(self, token_hash: str) -> ParticipantState | None:
        row = self._first(_BY_TOKEN_HASH, {"token_hash": token_hash})
        return None if row is None else ParticipantState.from_row(tuple(row))

    def by_worker(self, mode: str, worker_key: str) -> tuple[ParticipantState, str, str] | None:
        """A worker's run in ``mode``: its participant, assignment id and token hash."""
        row = self._first(_BY_WORKER, {"mode": mode, "worker_key": worker_key})
        if row is None:
            return None
        *columns, assignment_id, token_hash = row
        return ParticipantState.from_row(tuple(columns)), assignment_id, token_hash

    def lock(self, state: ParticipantState) -> None:
        """Re-read the participant inside the open write transaction (the row locked)."""
        row = self._first(_LOCKED, {"participant_id": state.id})
        assert row is not None, f"participant {state.id} is gone"
        state.reload(tuple(row))

    def claim(self, state: ParticipantState, now: datetime) -> None:
        """Take the participant's row in the open write transaction, as :meth:`lock` does,
        with one statement instead of a second read: an UPDATE that writes
        ``last_seen_at`` (``now``; kept as it was once the participant has completed) only
        where the fields that every other writer changes
        (:data:`~app.services.participant.participant_state.CHANGED_BY_OTHERS`) are still as this
        request read them. That UPDATE holds the row as ``SELECT ... FOR UPDATE`` would;
        where it finds the row changed, the row is read again under the lock."""
        seen_at = state.last_seen_at if state.status == "completed" else now
        params = {f"read_{name}": state._stored[name] for name in CHANGED_BY_OTHERS}
        claimed = self._execute(_CLAIM, {"participant_id": state.id, "seen_at": seen_at, **params})
        if claimed == 1:
            state.last_seen_at = state._stored["last_seen_at"] = seen_at
        else:
            self.lock(state)

    def save(self, state: ParticipantState) -> None:
        """Write the fields that changed since the last read or save (nothing if none did)."""
        changed = state.changes()
        if changed:
            params = {f"new_{name}": value for name, value in changed.items()}
            self._execute(_update(frozenset(changed)), {"participant_id": state.id, **params})
            state._stored.update(changed)

    def create(self, values: Mapping[str, Any]) -> int:
        """Insert a new participant's row; its id."""
        return int(self.db.execute(_INSERT_PARTICIPANT, dict(values)).scalar_one())

    def study_for_arrival(self) -> Row[Any] | None:
        """The study's row as an arrival needs it (stimulus set, recruitment, targets,
        config), locked for the arrival's write transaction on PostgreSQL."""
        return self.db.execute(_STUDY_FOR_ARRIVAL).first()

    def was_deleted(self, mode: str, worker_hash: str) -> bool:
        """Whether a run of the worker of this keyed hash was deleted at their request."""
        query = select(Deletion.id).where(
            Deletion.mode == mode, Deletion.worker_hash == worker_hash
        )
        return self.db.execute(query.limit(1)).first() is not None

    def renew_token(self, participant_id: int, token_hash: str) -> None:
        self.db.execute(
            update(Participant)
            .where(Participant.id == participant_id)
            .values(token_hash=token_hash)
        )

    def free_slot(self, participant_id: int, reason: str) -> None:
        """Give up the participant's condition slot (``slot_freed``), if it holds one."""
        self._execute(_SCREENED_OUT, {"participant_id": participant_id, "slot_freed": reason})

    # -- answers ---------------------------------------------------------------------------

    def insert(self, table: AnswerTable, *rows: Mapping[str, Any]) -> None:
        """Insert rows of one table (all with the same keys) at once, in the open
        transaction; columns left out take their defaults."""
        if not rows:
            return
        statement = _INSERTS[table]
        if self._prepared:
            statement.prepared.insert(self.db, rows)
        else:
            self.db.execute(statement.core, [dict(row) for row in rows])

    def instruction_attempts(self, participant_id: int) -> int:
        return int(self._scalar(_ATTEMPTS, {"participant_id": participant_id}) or 0)

    def views(self, participant_id: int, robot: str) -> list[tuple[int, bool]]:
        """Each demo view report of the robot: (demo index, whether it was complete)."""
        rows = self._all(_VIEWS, {"participant_id": participant_id, "robot": robot})
        return [(int(index), bool(complete)) for index, complete in rows]

    def viewed(self, participant_id: int, robot: str) -> set[int]:
        """The robot's demonstrations reported complete."""
        rows = self._all(_VIEWED, {"participant_id": participant_id, "robot": robot})
        return {int(index) for (index,) in rows}

    def moves(self, participant_id: int, robot: str) -> list[tuple[str, str]]:
        """The game's rounds with the robot, in order: (the human's, the robot's object)."""
        rows = self._all(_MOVES, {"participant_id": participant_id, "robot": robot})
        return [(human, pick) for human, pick in rows]

    def selected_estimates(self, participant_id: int, robot: str) -> set[int]:
        rows = self._all(_SELECTED_ESTIMATES, {"participant_id": participant_id, "robot": robot})
        return {int(index) for (index,) in rows}

    def latest_probe(self, participant_id: int, robot: str) -> tuple[int, set[int]] | None:
        """The robot's last stored probe: its number and its selected query points."""
        rows = self._all(_LATEST_PROBE, {"participant_id": participant_id, "robot": robot})
        if not rows:
            return None
        latest = int(rows[0][0])
        return latest, {
            int(index) for probe, index, selected in rows if probe == latest and selected
        }

    def probes(self, participant_id: int, robot: str) -> dict[int, set[int]]:
        """Each stored probe's selected query points, by probe number."""
        out: dict[int, set[int]] = {}
        for probe, index, selected in self._all(
            _PROBES, {"participant_id": participant_id, "robot": robot}
        ):
            chosen = out.setdefault(int(probe), set())
            if selected:
                chosen.add(int(index))
        return out

    def ratings(self, participant_id: int, robot: str) -> dict[str, int]:
        rows = self._all(_RATINGS, {"participant_id": participant_id, "robot": robot})
        return {item: int(value) for item, value in rows}

    def demographics(self, participant_id: int) -> tuple[int | None, str | None, str | None] | None:
        """The stored demographics (age, gender, feedback), if any."""
        row = self._first(_DEMOGRAPHICS, {"participant_id": participant_id})
        return None if row is None else (row[0], row[1], row[2])

    def count_events(self, participant_id: int, kinds: Sequence[str]) -> int:
        """How many of the participant's events are of these kinds."""
        params = {"participant_id": participant_id, "kinds": list(kinds)}
        return int(self.db.execute(_COUNT_EVENTS, params).scalar() or 0)

    # -- the adaptive condition's planned demonstrations -----------------------------------

    def planned_demos(self, participant_id: int, robot: str) -> dict[int, Row[Any]]:
        """The robot's planned demonstration rows, by demo index."""
        rows = self.db.execute(_PLANNED_ROWS, {"participant_id": participant_id, "robot": robot})
        return {r.demo_index: r for r in rows}

    def planned_demo(self, participant_id: int, robot: str, demo_index: int) -> Row[Any] | None:
        params = {"participant_id": participant_id, "robot": robot, "demo_index": demo_index}
        return self.db.execute(_PLANNED_ROW, params).first()

    def resolve_planned(
        self, participant_id: int, robot: str, demo_index: int, values: Mapping[str, Any]
    ) -> None:
        """Write a pending planned demonstration's result (nothing if it is no longer
        pending: the first resolution wins)."""
        self.db.execute(
            update(_PLANNED)
            .where(
                _PLANNED.c.participant_id == participant_id,
                _PLANNED.c.robot == robot,
                _PLANNED.c.demo_index == demo_index,
                _PLANNED.c.status == "pending",
            )
            .values(dict(values))
        )

    def retake_planned(self, row_id: int, now: datetime) -> None:
        """Take over a pending planned demonstration left stale (one more attempt)."""
        self.db.execute(
            update(_PLANNED)
            .where(_PLANNED.c.id == row_id, _PLANNED.c.status == "pending")
            .values(attempts=_PLANNED.c.attempts + 1, created_at=now)
        )
