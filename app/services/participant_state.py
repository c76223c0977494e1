"""A participant as the participant API sees it: a plain value read and written with Core
statements, not an ORM object.

Every participant request loads one (by its token's hash) and answers change a few of its
fields under the write lock; the unit of work's bookkeeping for that one row cost more
than the request's own work. :func:`lock` re-reads the row inside the write transaction
(``SELECT ... FOR UPDATE`` on PostgreSQL; SQLite's ``BEGIN IMMEDIATE`` already holds the
lock), and :func:`save` writes back exactly the fields that changed, in one UPDATE.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from datetime import datetime
from functools import lru_cache
from typing import Any

from sqlalchemy import Connection, Table, bindparam, select, update

from app.models import Participant
from app.prepared import Prepared

_TABLE: Table = Participant.__table__  # type: ignore[assignment]


@dataclass
class ParticipantState:
    id: int
    public_id: str
    source: str
    mode: str
    condition: str
    robot_order: list[str]
    # traversal: the pool draw of each robot, {robot: index}; None otherwise
    draws: dict[str, int] | None
    probe_steps: int
    step_index: int
    status: str
    stimulus_set_id: int
    game_seed: int
    completion_code: str | None
    consent_at: datetime
    last_seen_at: datetime
    completed_at: datetime | None
    step_started_at: datetime | None
    first_answer_at: datetime | None
    # The values as last read from or written to the database.
    _stored: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def from_row(cls, row: tuple[Any, ...]) -> ParticipantState:
        """From a row of :data:`COLUMNS`, in that order."""
        values = dict(zip(COLUMNS, row, strict=True))
        state = cls(**values)
        state._stored = values.copy()
        return state

    def reload(self, row: tuple[Any, ...]) -> None:
        values = dict(zip(COLUMNS, row, strict=True))
        for name, value in values.items():
            setattr(self, name, value)
        self._stored = values

    def changes(self) -> dict[str, Any]:
        changed = {}
        for name in COLUMNS:
            value = getattr(self, name)
            if value != self._stored.get(name):
                changed[name] = list(value) if isinstance(value, list) else value
        return changed

    def draw(self, robot: str) -> int | None:
        """The traversal draw of ``robot`` this participant is shown (None: not traversal)."""
        return None if self.draws is None else self.draws.get(robot)


COLUMNS = tuple(f.name for f in fields(ParticipantState) if not f.name.startswith("_"))
_SELECT = select(*(_TABLE.c[name] for name in COLUMNS))
# Built once and run on the driver (see app.prepared): these run on every request.
_BY_TOKEN_HASH = Prepared(_SELECT.where(_TABLE.c.token_hash == bindparam("token_hash")))
_LOCKED = Prepared(_SELECT.where(_TABLE.c.id == bindparam("participant_id")).with_for_update())


def by_token_hash(db: Connection, token_hash: str) -> ParticipantState | None:
    row = _BY_TOKEN_HASH.first(db, {"token_hash": token_hash})
    return None if row is None else ParticipantState.from_row(row)


def lock(db: Connection, state: ParticipantState) -> None:
    """Re-read the participant inside the open write transaction (the row locked)."""
    row = _LOCKED.first(db, {"participant_id": state.id})
    assert row is not None, f"participant {state.id} is gone"
    state.reload(row)


# What shows that another request wrote the row since it was read: every answer and
# touch writes last_seen_at (to its own moment), the abandonment sweep writes the status,
# and a completed participant's row no longer changes in what a request reads.
CHANGED_BY_OTHERS = ("last_seen_at", "status", "step_index")
_CLAIM = Prepared(
    update(_TABLE)
    .where(
        _TABLE.c.id == bindparam("participant_id"),
        *(_TABLE.c[name] == bindparam(f"read_{name}") for name in CHANGED_BY_OTHERS),
    )
    .values(last_seen_at=bindparam("seen_at"))
)


def claim(db: Connection, state: ParticipantState, now: datetime) -> None:
    """Take the participant's row in the open write transaction, as :func:`lock` does,
    with one statement instead of a second read: an UPDATE that writes ``last_seen_at``
    (``now``; kept as it was once the participant has completed) only where the fields
    that every other writer changes are still as this request read them. That UPDATE holds
    the row as ``SELECT ... FOR UPDATE`` would; where it finds the row changed, the row
    is read again under the lock."""
    seen_at = state.last_seen_at if state.status == "completed" else now
    params = {f"read_{name}": state._stored[name] for name in CHANGED_BY_OTHERS}
    if _CLAIM.execute(db, {"participant_id": state.id, "seen_at": seen_at, **params}) == 1:
        state.last_seen_at = state._stored["last_seen_at"] = seen_at
    else:
        lock(db, state)


def save(db: Connection, state: ParticipantState) -> None:
    """Write the fields that changed since the last read or save (nothing if none did)."""
    changed = state.changes()
    if changed:
        _update(frozenset(changed)).execute(db, {"participant_id": state.id, **changed})
        state._stored.update(changed)


@lru_cache(maxsize=256)
def _update(columns: frozenset[str]) -> Prepared:
    """The UPDATE of these columns, built once per set of columns (an answer changes one
    of a handful of sets) so that its compiled form is reused."""
    return Prepared(
        update(_TABLE)
        .where(_TABLE.c.id == bindparam("participant_id"))
        .values({name: bindparam(name) for name in sorted(columns)})
    )
