"""The noisy-OR belief model against independent formulas; its selection by config."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner import PlannerError
from planner import belief as bm
from planner.config import from_dict, load_config


# -- noisy-OR ------------------------------------------------------------------------------
def _distance_sq(point: np.ndarray, path: np.ndarray) -> float:
    """Squared distance of one point to a polyline, segment by segment (reference)."""
    best = math.inf
    for a, b in zip(path[:-1], path[1:], strict=True):
        ab = b - a
        t = 0.0 if not ab.any() else min(1.0, max(0.0, float((point - a) @ ab / (ab @ ab))))
        best = min(best, float(np.sum((a + t * ab - point) ** 2)))
    return best


@pytest.fixture(scope="module")
def noisy_case():
    rng = np.random.default_rng(3)
    points = rng.uniform(0.0, 1.0, size=(200, 2))
    paths = [np.cumsum(rng.normal(0, 0.1, size=(6, 2)), axis=0) + 0.5 for _ in range(3)]
    return points, paths


def test_noisy_or_is_the_independent_formula(noisy_case):
    points, paths = noisy_case
    model = bm.NoisyOrModel(gamma=40.0)
    scale = 1.3
    got = bm.belief_after(model, points, paths, scale)
    for x, b in zip(points, got, strict=True):
        ks = [math.exp(-40.0 * _distance_sq(x, p) / scale**2) for p in paths]
        assert b == pytest.approx(1.0 - math.prod(1.0 - k for k in ks), abs=1e-12)
    # no path: zero belief, and {b > 0.5} empty
    np.testing.assert_array_equal(bm.belief_after(model, points, [], scale), 0.0)


def test_noisy_or_properties(noisy_case):
    points, paths = noisy_case
    model = bm.NoisyOrModel(gamma=40.0)
    b = bm.belief_after(model, points, paths, 1.0)
    assert np.all((b >= 0.0) & (b <= 1.0))
    for path in paths:  # at least each single path's kernel
        k = np.exp(-40.0 * bm.squared_distance_to_path(points, path))
        assert np.all(b >= k - 1e-12)
        np.testing.assert_allclose(bm.belief_after(model, points, [path], 1.0), k)
    # order does not matter, and another path never lowers the belief (no forgetting)
    np.testing.assert_allclose(bm.belief_after(model, points, paths[::-1], 1.0), b)
    fewer = bm.belief_after(model, points, paths[:2], 1.0)
    assert np.all(b >= fewer - 1e-15)
    # one path: b > 0.5 exactly within d < ln 2 / gamma (normalised squared distance)
    one = np.array([[0.0, 0.0], [1.0, 0.0]])
    r = math.sqrt(math.log(2.0) / 40.0)
    near = np.array([[0.5, 0.999 * r]])
    far = np.array([[0.5, 1.001 * r]])
    assert bm.belief_after(model, near, [one], 1.0)[0] > 0.5
    assert bm.belief_after(model, far, [one], 1.0)[0] < 0.5


def test_the_mixture_forgets_where_the_noisy_or_does_not():
    points = np.array([[0.0, 0.0]])
    near = np.array([[0.0, 0.0], [0.01, 0.0]])
    away = np.array([[1.0, 1.0], [1.0, 0.9]])
    mix, nor = bm.BeliefModel(), bm.NoisyOrModel()
    assert (
        bm.belief_after(mix, points, [near, away], 1.0)[0]
        < bm.belief_after(mix, points, [near], 1.0)[0]
    )
    assert (
        bm.belief_after(nor, points, [near, away], 1.0)[0]
        >= bm.belief_after(nor, points, [near], 1.0)[0]
    )


def test_belief_kind_is_selected_by_config():
    raw = load_config().to_dict()
    assert "kind" not in raw["belief"]  # the default mixture keeps the old hashes
    raw["belief"]["kind"] = "noisy_or"
    cfg = from_dict(raw)
    assert isinstance(cfg.belief, bm.NoisyOrModel) and cfg.belief.KIND == "noisy_or"
    assert from_dict(cfg.to_dict()).belief == cfg.belief
    assert cfg.hash() != load_config().hash()
    raw["belief"]["kind"] = "mixture"
    assert type(from_dict(raw).belief) is bm.BeliefModel
    raw["belief"]["kind"] = "nope"
    with pytest.raises(PlannerError, match="kind"):
        from_dict(raw)
