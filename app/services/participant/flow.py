"""The participant's steps, in order: a pure function of the robot order, the number of
probe steps per robot and an index.

Index 0 is the instructions; then, per robot in the participant's order, calibration,
estimate, collaboration and survey (indices 1..12 for three robots); then
demographics (13) and done (14).

With probes (``probes`` > 0: the adaptive condition, or a study config with ``probes:
true``) a robot's calibration is split by demonstration: calibration of demo 0, then for
t = 1..probes a probe and the calibration of demo t, then estimate, collaboration and
survey. Those steps carry ``demo``: the demonstration the step shows (calibration) or the
one that follows it (probe).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

from app.vocabulary import PROBE, StepKind
from app.vocabulary import ROBOT_STEP_KINDS as ROBOT_KINDS


@dataclass(frozen=True)
class Step:
    index: int
    total: int
    kind: StepKind
    robot: str | None
    # With probes: the demonstration a calibration step shows, or a probe step precedes.
    demo: int | None = None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "index": self.index,
            "total": self.total,
            "kind": self.kind,
            "robot": self.robot,
        }
        if self.demo is not None:
            out["demo"] = self.demo
        return out


@lru_cache(maxsize=8)
def robot_kinds(probes: int = 0) -> tuple[tuple[StepKind, int | None], ...]:
    """One robot's steps as (kind, demo) pairs."""
    if probes <= 0:
        return tuple((kind, None) for kind in ROBOT_KINDS)
    split: list[tuple[StepKind, int | None]] = [("calibration", 0)]
    for t in range(1, probes + 1):
        split += [(PROBE, t), ("calibration", t)]
    return (*split, *((kind, None) for kind in ROBOT_KINDS[1:]))


def total_steps(robot_order: Sequence[str], probes: int = 0) -> int:
    return 1 + len(robot_kinds(probes)) * len(robot_order) + 2


def step_at(robot_order: Sequence[str], index: int, probes: int = 0) -> Step:
    total = total_steps(robot_order, probes)
    if not 0 <= index < total:
        raise ValueError(f"step index {index} is outside 0..{total - 1}")
    if index == 0:
        return Step(0, total, "instructions", None)
    if index == total - 2:
        return Step(index, total, "demographics", None)
    if index == total - 1:
        return Step(index, total, "done", None)
    kinds = robot_kinds(probes)
    robot, position = divmod(index - 1, len(kinds))
    kind, demo = kinds[position]
    return Step(index, total, kind, robot_order[robot], demo)


def index_of(
    robot_order: Sequence[str],
    kind: StepKind,
    robot: str | None = None,
    probes: int = 0,
    demo: int | None = None,
) -> int:
    """The index of a step; ``robot`` is needed for the per-robot kinds, and with probes
    ``demo`` names which calibration or probe step (the first calibration, the first
    probe when not given)."""
    total = total_steps(robot_order, probes)
    if kind == "instructions":
        return 0
    if kind == "demographics":
        return total - 2
    if kind == "done":
        return total - 1
    if robot is None:
        raise ValueError(f"step kind {kind!r} needs a robot")
    kinds = robot_kinds(probes)
    if demo is None:
        position = next(i for i, (k, _) in enumerate(kinds) if k == kind)
    else:
        position = kinds.index((kind, demo))
    return 1 + len(kinds) * list(robot_order).index(robot) + position
