"""The participant's steps, in order: a pure function of the robot order and an index.

Index 0 is the instructions; then, per robot in the participant's order, calibration,
estimate, collaboration and survey (indices 1..12 for three robots); then
demographics (13) and done (14).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from app.vocabulary import ROBOT_STEP_KINDS as ROBOT_KINDS


@dataclass(frozen=True)
class Step:
    index: int
    total: int
    kind: str
    robot: str | None

    def to_dict(self) -> dict[str, Any]:
        return {"index": self.index, "total": self.total, "kind": self.kind, "robot": self.robot}


def total_steps(robot_order: Sequence[str]) -> int:
    return 1 + len(ROBOT_KINDS) * len(robot_order) + 2


def step_at(robot_order: Sequence[str], index: int) -> Step:
    total = total_steps(robot_order)
    if not 0 <= index < total:
        raise ValueError(f"step index {index} is outside 0..{total - 1}")
    if index == 0:
        return Step(0, total, "instructions", None)
    if index == total - 2:
        return Step(index, total, "demographics", None)
    if index == total - 1:
        return Step(index, total, "done", None)
    robot, kind = divmod(index - 1, len(ROBOT_KINDS))
    return Step(index, total, ROBOT_KINDS[kind], robot_order[robot])


def index_of(robot_order: Sequence[str], kind: str, robot: str | None = None) -> int:
    """The index of a step; ``robot`` is needed for the per-robot kinds."""
    total = total_steps(robot_order)
    if kind == "instructions":
        return 0
    if kind == "demographics":
        return total - 2
    if kind == "done":
        return total - 1
    if robot is None:
        raise ValueError(f"step kind {kind!r} needs a robot")
    return 1 + len(ROBOT_KINDS) * list(robot_order).index(robot) + ROBOT_KINDS.index(kind)
