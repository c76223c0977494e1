"""The simulated human's belief about where the robot can reach.

One model, used by the planner's cost, the task planning, the simulation and
the analysis (see docs/belief-model.md for the derivation and the reason for
the normalisation).

Each workspace point x carries an independent Bernoulli belief b(x) = P(x is
reachable). After a demonstration xi with end-effector path P the human
updates it by Bayes' rule with

    p(xi | x reachable)   = w * exp(-gamma * d) + (1 - w) * c
    p(xi | x unreachable) = c,           c = exp(-gamma * d0)

where d is the squared distance from x to the path's closest segment, divided
by the squared workspace width (so gamma is the same number for a 0.4 m and
a 1.6 m workspace shown on the same screen). Hence

    b' = b * L / (b * L + 1 - b),   L = w * exp(-gamma * (d - d0)) + 1 - w.

With w = 1 this is the paper's b' ~ b exp(-gamma d) with a Bernoulli
normalisation; w < 1 keeps a point far from one path recoverable by a later
path (see the docs). This is the mixture, :class:`BeliefModel` (config ``belief.kind`` absent or
``"mixture"``), the default.

:class:`NoisyOrModel` (config ``belief.kind = "noisy_or"``) is an alternative for
the sensitivity runs: each path i alone would convince the human with
probability k(d_i) = exp(-gamma * d_i) (the same kernel and the same normalised
distance), and the paths act as independent causes,

    b(x) = 1 - prod_i (1 - k(d_i(x))),   i.e.  b' = b + (1 - b) * k(d),

starting from b = 0 before any path. It never lowers a belief (no forgetting),
has no d0 and no w, and a single path's {b > 0.5} is d < ln 2 / gamma. ``prior``
(b0) is still the uniform belief the static cost assumes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

KINDS = ("mixture", "noisy_or")


@dataclass(frozen=True)
class BeliefModel:
    gamma: float = 300.0  # extrapolation sharpness, per (workspace width)^2
    d0: float = 0.01  # reference squared distance (normalised): evidence neutral here
    weight: float = 0.5  # w: how much a path is taken to speak about nearby points
    prior: float = 0.5  # b0, uniform; {b > 0.5} starts empty

    KIND: ClassVar[str] = "mixture"

    def __post_init__(self) -> None:
        if not 0.0 < self.weight <= 1.0:
            raise ValueError(f"weight: expected in (0, 1], got {self.weight}")
        if not 0.0 < self.prior < 1.0:
            raise ValueError(f"prior: expected in (0, 1), got {self.prior}")
        if self.gamma <= 0 or self.d0 <= 0:
            raise ValueError("gamma and d0 must be positive")


@dataclass(frozen=True)
class NoisyOrModel(BeliefModel):
    """The noisy-OR over paths (module docstring); ``d0`` and ``weight`` are unused."""

    KIND: ClassVar[str] = "noisy_or"


MODELS: dict[str, type[BeliefModel]] = {"mixture": BeliefModel, "noisy_or": NoisyOrModel}


def make_model(kind: str = "mixture", **fields: float) -> BeliefModel:
    """The belief model of ``kind`` (:data:`KINDS`) with ``fields``."""
    if kind not in MODELS:
        raise ValueError(f"kind: expected one of {list(KINDS)}, got {kind!r}")
    return MODELS[kind](**fields)


def squared_distance_to_path(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Squared distance from each of ``points`` (M, 2) to the polyline ``path`` (K, 2),
    or in 3D from points (M, 3) to a path (K, 3).

    Uses the path's segments (a single-point path is its point). Returns (M,).
    """
    points = np.asarray(points, dtype=float)
    path = np.asarray(path, dtype=float)
    if points.ndim != 2 or points.shape[1] not in (2, 3):
        raise ValueError(f"points: expected shape (M, 2) or (M, 3), got {points.shape}")
    dims = points.shape[1]
    if path.ndim != 2 or path.shape[1] != dims or len(path) == 0:
        raise ValueError(f"path: expected shape (K, {dims}) with K >= 1, got {path.shape}")
    if len(path) == 1:
        return np.sum((points - path[0]) ** 2, axis=1)
    if dims == 3:
        return _squared_distance_3d(points, path)
    a = path[:-1]  # (S, 2): segment s runs from a[s] to a[s] + ab[s]
    ab = path[1:] - a
    denom = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)  # (S,)
    # x and y apart, in place: (M, S) arrays and no (M, S, 2) temporaries
    dx = points[:, :1] - a[:, 0]
    dy = points[:, 1:] - a[:, 1]
    t = (dx * ab[:, 0] + dy * ab[:, 1]) / denom  # the closest point's place on each segment
    np.clip(t, 0.0, 1.0, out=t)
    dx -= t * ab[:, 0]
    dy -= t * ab[:, 1]
    dx *= dx
    dy *= dy
    dx += dy
    return dx.min(axis=1)


def _squared_distance_3d(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """:func:`squared_distance_to_path` for points (M, 3) and a path (K >= 2, 3)."""
    a = path[:-1]
    ab = path[1:] - a
    denom = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    d = [points[:, k : k + 1] - a[:, k] for k in range(3)]  # (M, S) each
    t = (d[0] * ab[:, 0] + d[1] * ab[:, 1] + d[2] * ab[:, 2]) / denom
    np.clip(t, 0.0, 1.0, out=t)
    total = np.zeros_like(t)
    for k in range(3):
        d[k] -= t * ab[:, k]
        total += d[k] * d[k]
    return total.min(axis=1)


def prior(model: BeliefModel, n_points: int) -> np.ndarray:
    """The belief before any path, of shape (n_points,): b0 (mixture), 0 (noisy-OR)."""
    return np.full(n_points, model.prior if model.KIND == "mixture" else 0.0)


def kernel(model: BeliefModel, d: np.ndarray) -> np.ndarray:
    """k(d) = exp(-gamma * d) of a normalised squared distance ``d``."""
    return np.exp(-model.gamma * np.asarray(d, dtype=float))


def update(
    model: BeliefModel, belief: np.ndarray, points: np.ndarray, path: np.ndarray, scale: float
) -> np.ndarray:
    """Belief after watching one end-effector ``path`` (K, 2).

    ``belief`` of shape (M,) at ``points`` (M, 2); ``scale`` is the workspace
    width in metres. Returns the new belief of shape (M,), in (0, 1) for the
    mixture, in [0, 1] for the noisy-OR.
    """
    belief = np.asarray(belief, dtype=float)
    if belief.shape != (len(points),):
        raise ValueError(f"belief: expected shape ({len(points)},), got {belief.shape}")
    d = squared_distance_to_path(points, path) / scale**2
    return update_from_distances(model, belief, d)


def update_from_distances(model: BeliefModel, belief: np.ndarray, d: np.ndarray) -> np.ndarray:
    """:func:`update` from the points' normalised squared distances ``d`` (M,) to the path
    (squared distance / workspace width^2), for callers that compute them once."""
    if model.KIND == "noisy_or":
        return np.asarray(belief + (1.0 - belief) * kernel(model, d))
    # L = w exp(-gamma (d - d0)) + 1 - w, evaluated without overflow at d ~ 0
    ratio = model.weight * np.exp(-model.gamma * (d - model.d0)) + (1.0 - model.weight)
    num = belief * ratio
    return np.asarray(num / (num + (1.0 - belief)))


def belief_after(
    model: BeliefModel, points: np.ndarray, paths: Sequence[np.ndarray], scale: float
) -> np.ndarray:
    """Belief at ``points`` (M, 2) after the demonstrations ``paths`` in order; (M,)."""
    b = prior(model, len(points))
    for path in paths:
        b = update(model, b, points, path, scale)
    return b


def calibration_error(belief: np.ndarray, truth: np.ndarray) -> float:
    """The paper's sigma: sum over the grid of |b(x) - f(x)|."""
    return float(np.sum(np.abs(np.asarray(belief) - np.asarray(truth, dtype=float))))


def estimate(belief: np.ndarray) -> np.ndarray:
    """The simulated participant's estimate {x : b(x) > 0.5}, bool of the belief's shape."""
    return np.asarray(belief) > 0.5


def estimate_with_lapses(belief: np.ndarray, rng: np.random.Generator, lapse: float) -> np.ndarray:
    """The estimate a simulated person marks: :func:`estimate`, each point's answer then
    flipped with probability ``lapse`` (one uniform draw per point from ``rng``, in the
    belief's order); bool of the belief's shape."""
    flips = rng.random(np.shape(belief)) < lapse
    return np.asarray(estimate(belief) ^ flips)
