"""A participant as the participant API sees it: a plain value, not an ORM object, read
and written by :class:`~app.services.participant.participant_store.ParticipantStore`.

Every participant request loads one (by its token's hash) and answers change a few of its
fields under the write lock; the unit of work's bookkeeping for that one row cost more
than the request's own work. The value remembers what was last read or written
(:meth:`ParticipantState.changes`), so that the store writes back exactly the fields
that changed, in one UPDATE.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from datetime import datetime
from typing import Any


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

# What shows that another request wrote the row since it was read: every answer and
# touch writes last_seen_at (to its own moment), the abandonment sweep writes the status,
# and a completed participant's row no longer changes in what a request reads (see
# ParticipantStore.claim).
CHANGED_BY_OTHERS = ("last_seen_at", "status", "step_index")
