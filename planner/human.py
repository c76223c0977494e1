"""The simulated human of the paper: Boltzmann noisily-rational in the collaboration game.

After the demonstrations the human holds a belief ``b`` over the workspace; for
each object it reads ``p_i = b(x_i)``, the probability that the robot can reach
object ``i``, and treats the objects' reachability as independent Bernoulli
variables (clipped to ``[PROBABILITY_FLOOR, 1 - PROBABILITY_FLOOR]`` so that no
robot move is ever impossible under the belief).

Decision model
--------------
At each round the human scores every remaining object ``a`` by its expected team
reward ``Q(a)``: the final reward ``1.5 * objects - 2 * rounds`` expected if it
takes ``a`` now and plays the rest of the game rationally, with the robot's
uniform policy, under its belief. The expectation is exact: a recursion over the
(small) game with the belief kept as a distribution over the ``2^n`` reachability
configurations of the objects, conditioned (Bayes' rule) on what the human sees
the robot do in each round -- a robot pick shows that object reachable and makes
the other candidates a little less likely; a robot that does nothing shows every
remaining object unreachable. The human then picks ``a`` with probability
``softmax(Q / temperature)``, through an explicit generator. ``temperature`` is in
reward units: with 0.5, a pick believed to cost one extra round (2 points) is
``e^4 ~ 55`` times less likely than the best one. ``temperature = 0`` is the
rational human (argmax, ties split evenly).

:func:`expected_reward` is the exact expected reward of this human playing the
real game (true reachability, uniform robot), used by the simulation;
:func:`simulate_game` samples one game, for checks and for the server's pilots.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from planner.game import (
    ROUND_PENALTY,
    GameError,
    GameObject,
    GameState,
    apply_human_move,
    new_game,
    robot_rng,
    team_reward,
)

__all__ = [
    "DEFAULT_TEMPERATURE",
    "PROBABILITY_FLOOR",
    "ReachabilityBelief",
    "action_values",
    "choice_probabilities",
    "BoltzmannHuman",
    "expected_reward",
    "simulate_game",
]

DEFAULT_TEMPERATURE = 0.5
"""Boltzmann temperature in reward units (the config's ``human.temperature`` overrides it)."""

PROBABILITY_FLOOR = 1e-6
"""Object probabilities are clipped to ``[floor, 1 - floor]``."""

_MAX_OBJECTS = 12
_TIE_TOLERANCE = 1e-9


def _popcount(mask: int) -> int:
    return bin(mask).count("1")


@dataclass(frozen=True)
class ReachabilityBelief:
    """The human's distribution over which of the game's objects the robot can reach.

    ``ids`` are the objects in game order; configuration ``c`` (an int bit mask, bit
    ``k`` for ``ids[k]``) has probability ``weights[c]``; ``weights`` is of shape
    ``(2 ** len(ids),)`` and sums to 1.
    """

    ids: tuple[str, ...]
    weights: tuple[float, ...]

    @classmethod
    def from_probabilities(
        cls, ids: Sequence[str], probabilities: Sequence[float]
    ) -> ReachabilityBelief:
        """Independent Bernoulli reachability, ``probabilities`` of shape ``(len(ids),)``."""
        ids = tuple(ids)
        p = np.asarray(probabilities, dtype=float)
        if p.shape != (len(ids),):
            raise GameError(f"expected {len(ids)} probabilities, got shape {p.shape}")
        if not np.all(np.isfinite(p)):
            raise GameError(f"probabilities must be finite, got {p.tolist()}")
        if len(ids) > _MAX_OBJECTS:
            raise GameError(f"at most {_MAX_OBJECTS} objects, got {len(ids)}")
        p = np.clip(p, PROBABILITY_FLOOR, 1.0 - PROBABILITY_FLOOR)
        n = len(ids)
        masks = np.arange(2**n)
        bits = (masks[:, None] >> np.arange(n)[None, :]) & 1  # (2^n, n)
        w = np.prod(np.where(bits == 1, p[None, :], 1.0 - p[None, :]), axis=1)
        return cls(ids, tuple(float(v) for v in w / w.sum()))

    def bit(self, object_id: str) -> int:
        try:
            return 1 << self.ids.index(object_id)
        except ValueError:
            raise GameError(
                f"unknown object {object_id!r}; the belief has {list(self.ids)}"
            ) from None

    def mask(self, object_ids: Sequence[str]) -> int:
        m = 0
        for i in object_ids:
            m |= self.bit(i)
        return m

    def marginal(self, object_id: str) -> float:
        """P(the robot can reach ``object_id``)."""
        b = self.bit(object_id)
        return float(sum(w for c, w in enumerate(self.weights) if c & b))

    def outcome_probabilities(self, left_mask: int) -> dict[int | None, float]:
        """P(robot's pick) over ``left_mask`` (the table after the human's pick), by bit or None."""
        return _outcomes(self.weights, left_mask)

    def condition(self, left_mask: int, outcome: int | None) -> ReachabilityBelief:
        """The belief after the robot picks ``outcome`` (a bit, or None) from ``left_mask``."""
        return ReachabilityBelief(self.ids, _condition(self.weights, left_mask, outcome))


def _likelihood(config: int, left_mask: int, outcome: int | None) -> float:
    reach = config & left_mask
    if outcome is None:
        return 1.0 if reach == 0 else 0.0
    if not reach & outcome:
        return 0.0
    return 1.0 / _popcount(reach)


def _outcomes(weights: tuple[float, ...], left_mask: int) -> dict[int | None, float]:
    out: dict[int | None, float] = {}
    for config, w in enumerate(weights):
        if w == 0.0:
            continue
        reach = config & left_mask
        if reach == 0:
            out[None] = out.get(None, 0.0) + w
            continue
        share = w / _popcount(reach)
        bit = 1
        while bit <= reach:
            if reach & bit:
                out[bit] = out.get(bit, 0.0) + share
            bit <<= 1
    return out


def _condition(
    weights: tuple[float, ...], left_mask: int, outcome: int | None
) -> tuple[float, ...]:
    post = [w * _likelihood(c, left_mask, outcome) for c, w in enumerate(weights)]
    total = sum(post)
    if total <= 0.0:
        raise GameError("the robot's move is impossible under the human's belief")
    return tuple(v / total for v in post)


class _Planner:
    """Exact expected rounds-to-go under a belief, with rational future play (memoised)."""

    def __init__(self) -> None:
        self._value: dict[tuple[int, tuple[float, ...]], float] = {}

    def rounds_after(self, remaining: int, weights: tuple[float, ...], pick: int) -> float:
        """Expected rounds, this one included, if the human takes bit ``pick`` now."""
        left = remaining & ~pick
        if left == 0:
            return 1.0
        expected = 0.0
        for outcome, prob in _outcomes(weights, left).items():
            if prob <= 0.0:
                continue
            rest = left if outcome is None else left & ~outcome
            expected += prob * self.value(rest, _condition(weights, left, outcome))
        return 1.0 + expected

    def value(self, remaining: int, weights: tuple[float, ...]) -> float:
        """Minimal expected rounds to clear ``remaining`` (rational play)."""
        if remaining == 0:
            return 0.0
        key = (remaining, tuple(round(w, 12) for w in weights))
        cached = self._value.get(key)
        if cached is not None:
            return cached
        best = min(self.rounds_after(remaining, weights, bit) for bit in _bits(remaining))
        self._value[key] = best
        return best


def _bits(mask: int) -> list[int]:
    out = []
    bit = 1
    while bit <= mask:
        if mask & bit:
            out.append(bit)
        bit <<= 1
    return out


def action_values(
    state: GameState, belief: ReachabilityBelief, planner: _Planner | None = None
) -> dict[str, float]:
    """``Q(a)`` for each remaining object: the expected final team reward of taking it now.

    Computed under ``belief`` (conditioned on the game so far), with rational play
    afterwards and the robot's uniform policy. Keys follow ``state.remaining``.
    """
    if state.done:
        raise GameError("the game is over: no move to value")
    if belief.ids != state.ids:
        raise GameError(f"belief is over {list(belief.ids)}, game over {list(state.ids)}")
    return _values(state.remaining, state.round, len(state.objects), belief, planner or _Planner())


def _values(
    remaining: tuple[str, ...],
    n_round: int,
    n_objects: int,
    belief: ReachabilityBelief,
    planner: _Planner,
) -> dict[str, float]:
    mask = belief.mask(remaining)
    return {
        i: team_reward(n_objects, n_round)
        - ROUND_PENALTY * planner.rounds_after(mask, belief.weights, belief.bit(i))
        for i in remaining
    }


def choice_probabilities(values: Mapping[str, float], temperature: float) -> dict[str, float]:
    """``softmax(Q / temperature)`` over the keys of ``values``; ``temperature = 0`` is argmax."""
    if not values:
        raise GameError("no action to choose from")
    if not np.isfinite(temperature) or temperature < 0:
        raise GameError(f"temperature must be finite and >= 0, got {temperature}")
    keys = list(values)
    q = np.array([values[k] for k in keys], dtype=float)
    if temperature == 0:
        best = q >= q.max() - _TIE_TOLERANCE
        p = best / best.sum()
    else:
        z = (q - q.max()) / temperature
        e = np.exp(z)
        p = e / e.sum()
    return {k: float(v) for k, v in zip(keys, p, strict=True)}


def _draw(probabilities: Mapping[str, float], rng: np.random.Generator) -> str:
    keys = list(probabilities)
    cum = np.cumsum([probabilities[k] for k in keys])
    u = rng.random() * cum[-1]
    return keys[min(int(np.searchsorted(cum, u, side="right")), len(keys) - 1)]


@dataclass
class BoltzmannHuman:
    """A Boltzmann noisily-rational player holding a belief about the robot's reach.

    ``belief`` is updated in place by :meth:`observe` as the game goes on.
    """

    belief: ReachabilityBelief
    temperature: float = DEFAULT_TEMPERATURE

    def __post_init__(self) -> None:
        self._planner = _Planner()

    @classmethod
    def from_probabilities(
        cls,
        objects: Sequence[GameObject],
        probabilities: Sequence[float],
        temperature: float = DEFAULT_TEMPERATURE,
    ) -> BoltzmannHuman:
        ids = [o.id for o in objects]
        return cls(ReachabilityBelief.from_probabilities(ids, probabilities), temperature)

    def policy(self, state: GameState) -> dict[str, float]:
        """P(pick) over the remaining objects."""
        return choice_probabilities(
            action_values(state, self.belief, self._planner), self.temperature
        )

    def choose(self, state: GameState, rng: np.random.Generator) -> str:
        """One pick drawn from :meth:`policy` with ``rng`` (one draw)."""
        return _draw(self.policy(state), rng)

    def observe(self, before: GameState, human: str, robot: str | None) -> None:
        """Condition the belief on the robot's answer to the human's pick ``human``."""
        left = self.belief.mask([i for i in before.remaining if i != human])
        outcome = None if robot is None else self.belief.bit(robot)
        self.belief = self.belief.condition(left, outcome)


def _object_probabilities(
    objects: Sequence[GameObject], probabilities: Sequence[float] | Mapping[str, float]
) -> list[float]:
    if isinstance(probabilities, Mapping):
        try:
            return [float(probabilities[o.id]) for o in objects]
        except KeyError as exc:
            raise GameError(f"no probability for object {exc.args[0]!r}") from None
    p = list(probabilities)
    if len(p) != len(objects):
        raise GameError(f"expected {len(objects)} probabilities, got {len(p)}")
    return [float(v) for v in p]


def expected_reward(
    objects: Sequence[GameObject],
    probabilities: Sequence[float] | Mapping[str, float],
    temperature: float = DEFAULT_TEMPERATURE,
) -> float:
    """Exact expected team reward of the Boltzmann human against the real uniform robot.

    ``probabilities``: the human's ``b(x_i)`` for each object (in ``objects``' order,
    or by id). The robot's picks follow the objects' true ``reachable`` flags.
    """
    objs = tuple(objects)
    start = new_game(objs)
    belief = ReachabilityBelief.from_probabilities(
        [o.id for o in objs], _object_probabilities(objs, probabilities)
    )
    planner = _Planner()
    reachable = {o.id for o in objs if o.reachable}
    n = len(objs)

    def expect(remaining: tuple[str, ...], n_round: int, b: ReachabilityBelief) -> float:
        if not remaining:
            return team_reward(n, n_round)
        policy = choice_probabilities(_values(remaining, n_round, n, b, planner), temperature)
        total = 0.0
        for pick, p_pick in policy.items():
            if p_pick <= 0.0:
                continue
            left = tuple(i for i in remaining if i != pick)
            candidates = [i for i in left if i in reachable]
            outcomes: list[str | None] = list(candidates) if candidates else [None]
            left_mask = b.mask(left)
            for robot in outcomes:
                rest = tuple(i for i in left if i != robot)
                nb = b.condition(left_mask, None if robot is None else b.bit(robot))
                total += p_pick / len(outcomes) * expect(rest, n_round + 1, nb)
        return total

    return expect(start.remaining, 0, belief)


def simulate_game(
    objects: Sequence[GameObject],
    probabilities: Sequence[float] | Mapping[str, float],
    human_rng: np.random.Generator,
    robot_seed: int | Sequence[int],
    temperature: float = DEFAULT_TEMPERATURE,
) -> GameState:
    """One game of the Boltzmann human (drawing with ``human_rng``) against the seeded robot."""
    objs = tuple(objects)
    human = BoltzmannHuman.from_probabilities(
        objs, _object_probabilities(objs, probabilities), temperature
    )
    state = new_game(objs)
    while not state.done:
        pick = human.choose(state, human_rng)
        before = state
        state, robot = apply_human_move(state, pick, robot_rng(robot_seed, state.round + 1))
        human.observe(before, pick, robot)
    return state
