"""The collaboration game of the paper ("Collaborative Table Clearing"), as a pure model.

Objects lie on the table; some of them the robot can reach. Each round the human
picks any remaining object, then the robot picks one of the remaining objects it
can reach, uniformly at random, or does nothing when none is left. The game ends
when the table is clear, and the team's reward is ``1.5 * objects - 2 * rounds``
(+2 for 4 objects cleared in 2 rounds, 0 in 3 rounds, -2 in 4).

The state is immutable: every move returns a new :class:`GameState`. The rules
live here once; the simulator (:mod:`planner.simulation`) and the study server
both call this module.

Determinism of the robot's picks
--------------------------------
The server must re-derive the robot's picks from a per-(participant, robot) seed
and the human's moves. :func:`play_round` therefore draws the robot's pick from
``robot_rng(seed, round)`` = ``numpy.random.default_rng([seed, round])``, where
``round`` is the round being played (1, 2, ...). The pick at round r depends only
on the seed, r and the table after the human's move, never on how many draws
happened before, so replaying the same human moves with the same seed gives the
same robot picks, in any process. :func:`replay` does exactly that. The candidate
list is ordered as the objects are in the game (the robot file's order), which
makes the mapping from a draw to an object stable too.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planner import PlannerError

__all__ = [
    "GameError",
    "GameObject",
    "Move",
    "GameState",
    "OBJECT_REWARD",
    "ROUND_PENALTY",
    "team_reward",
    "new_game",
    "objects_from_dicts",
    "robot_rng",
    "robot_pick",
    "apply_human_move",
    "play_round",
    "replay",
]

OBJECT_REWARD = 1.5
"""Reward per object cleared."""

ROUND_PENALTY = 2.0
"""Time penalty per round played."""


class GameError(PlannerError, ValueError):
    """A move or a game description that breaks the rules (e.g. an object not on the table)."""


@dataclass(frozen=True)
class GameObject:
    """One object on the table, in workspace coordinates (metres); ``z`` its height
    for a 3D robot (on a shelf), None on a plane."""

    id: str
    x: float
    y: float
    color: str
    reachable: bool
    z: float | None = None

    @property
    def position(self) -> tuple[float, ...]:
        """(x, y), or (x, y, z) in 3D."""
        return (self.x, self.y) if self.z is None else (self.x, self.y, self.z)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"id": self.id, "x": self.x, "y": self.y}
        if self.z is not None:
            out["z"] = self.z
        return {**out, "color": self.color, "reachable": self.reachable}


@dataclass(frozen=True)
class Move:
    """One round: the human's pick, then the robot's (``None`` when it could reach nothing)."""

    round: int
    human: str
    robot: str | None

    def to_dict(self) -> dict[str, Any]:
        return {"round": self.round, "human": self.human, "robot": self.robot}


@dataclass(frozen=True)
class GameState:
    """The table and the history of one game.

    ``remaining`` keeps the objects' order in ``objects``; ``round`` is the number
    of rounds played so far.
    """

    objects: tuple[GameObject, ...]
    remaining: tuple[str, ...]
    moves: tuple[Move, ...] = field(default=())

    @property
    def round(self) -> int:
        return len(self.moves)

    @property
    def done(self) -> bool:
        return not self.remaining

    @property
    def reward(self) -> float | None:
        """The team's reward once the table is clear, ``None`` before."""
        if not self.done:
            return None
        return team_reward(len(self.objects), self.round)

    def object(self, object_id: str) -> GameObject:
        for obj in self.objects:
            if obj.id == object_id:
                return obj
        raise GameError(f"unknown object {object_id!r}; the game has {list(self.ids)}")

    @property
    def ids(self) -> tuple[str, ...]:
        return tuple(obj.id for obj in self.objects)

    def robot_reachable_remaining(self) -> tuple[str, ...]:
        """The remaining objects the robot can reach, in the objects' order."""
        left = set(self.remaining)
        return tuple(obj.id for obj in self.objects if obj.reachable and obj.id in left)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready view, in the shape of the study API's game resource."""
        return {
            "objects": [
                {k: v for k, v in o.to_dict().items() if k != "reachable"} for o in self.objects
            ],
            "moves": [m.to_dict() for m in self.moves],
            "remaining": list(self.remaining),
            "round": self.round,
            "done": self.done,
            "reward": self.reward,
        }


def team_reward(n_objects: int, n_rounds: int) -> float:
    """``1.5 * objects - 2 * rounds``."""
    return OBJECT_REWARD * n_objects - ROUND_PENALTY * n_rounds


def new_game(objects: Iterable[GameObject]) -> GameState:
    """A fresh game with every object on the table."""
    objs = tuple(objects)
    if not objs:
        raise GameError("a game needs at least one object")
    ids = [o.id for o in objs]
    if len(set(ids)) != len(ids):
        raise GameError(f"object ids must be unique, got {ids}")
    for o in objs:
        if not isinstance(o.id, str) or not o.id:
            raise GameError(f"object ids are non-empty strings, got {o.id!r}")
    return GameState(objects=objs, remaining=tuple(ids))


def objects_from_dicts(items: Iterable[Mapping[str, Any]]) -> tuple[GameObject, ...]:
    """Objects from a robot file's or bundle's ``objects`` (keys id, x, y, color,
    reachable; z for a 3D robot's)."""
    out = []
    for i, item in enumerate(items):
        try:
            out.append(
                GameObject(
                    id=str(item["id"]),
                    x=float(item["x"]),
                    y=float(item["y"]),
                    color=str(item.get("color", "")),
                    reachable=bool(item["reachable"]),
                    z=None if item.get("z") is None else float(item["z"]),
                )
            )
        except KeyError as exc:
            raise GameError(f"object {i} lacks the key {exc.args[0]!r}") from None
    return tuple(out)


def robot_rng(seed: int | Sequence[int], round_number: int) -> np.random.Generator:
    """The generator of the robot's pick at round ``round_number`` (1-based) of a seeded game."""
    seq = [int(s) for s in (seed if isinstance(seed, Sequence) else [seed])]
    return np.random.default_rng([*seq, int(round_number)])


def robot_pick(state: GameState, rng: np.random.Generator) -> str | None:
    """The robot's uniform policy: one remaining reachable object, or ``None`` if none is left.

    Exactly one draw (``rng.integers``) is made when there is a choice, none otherwise.
    """
    candidates = state.robot_reachable_remaining()
    if not candidates:
        return None
    if len(candidates) == 1:
        return candidates[0]
    return candidates[int(rng.integers(len(candidates)))]


def _without(remaining: tuple[str, ...], object_id: str | None) -> tuple[str, ...]:
    return tuple(i for i in remaining if i != object_id)


def apply_human_move(
    state: GameState, object_id: str, rng: np.random.Generator
) -> tuple[GameState, str | None]:
    """Play one round: the human takes ``object_id``, then the robot picks with ``rng``.

    Returns the new state and the robot's pick (``None`` if it could reach nothing).
    Raises :class:`GameError` when the game is over or the object is not on the table.
    """
    if state.done:
        raise GameError("the game is over: the table is clear")
    if object_id not in state.remaining:
        if object_id in state.ids:
            raise GameError(f"object {object_id!r} is no longer on the table")
        raise GameError(f"unknown object {object_id!r}; the game has {list(state.ids)}")
    after_human = GameState(state.objects, _without(state.remaining, object_id), state.moves)
    pick = robot_pick(after_human, rng)
    move = Move(round=state.round + 1, human=object_id, robot=pick)
    new_state = GameState(
        state.objects, _without(after_human.remaining, pick), (*state.moves, move)
    )
    return new_state, pick


def with_move(state: GameState, human: str, robot: str | None) -> GameState:
    """The state after a round as it was recorded (the human's and the robot's picks)."""
    remaining = tuple(i for i in state.remaining if i not in (human, robot))
    move = Move(round=state.round + 1, human=human, robot=robot)
    return GameState(state.objects, remaining, (*state.moves, move))


def from_moves(objects: Iterable[GameObject], moves: Iterable[tuple[str, str | None]]) -> GameState:
    """The game after recorded rounds ``(human, robot)``, in round order."""
    table = tuple(objects)
    state = GameState(objects=table, remaining=tuple(o.id for o in table))
    for human, robot in moves:
        state = with_move(state, human, robot)
    return state


def play_round(
    state: GameState, object_id: str, seed: int | Sequence[int]
) -> tuple[GameState, str | None]:
    """:func:`apply_human_move` with the robot's generator ``robot_rng(seed, state.round + 1)``."""
    return apply_human_move(state, object_id, robot_rng(seed, state.round + 1))


def replay(
    objects: Iterable[GameObject], human_moves: Iterable[str], seed: int | Sequence[int]
) -> GameState:
    """Re-derive a seeded game from the human's moves alone (see the module docstring)."""
    state = new_game(objects)
    for object_id in human_moves:
        state, _ = play_round(state, object_id, seed)
    return state
