"""The human belief model."""

from __future__ import annotations

import numpy as np
import pytest

from planner import belief as bm

MODEL = bm.BeliefModel()
RNG = np.random.default_rng(3)


def test_segment_distance_matches_dense_sampling():
    path = RNG.uniform(-1, 1, size=(6, 2))
    pts = RNG.uniform(-1.5, 1.5, size=(200, 2))
    t = np.linspace(0, 1, 4001)[:, None]
    dense = np.concatenate([a + t * (b - a) for a, b in zip(path[:-1], path[1:], strict=True)])
    brute = ((pts[:, None] - dense[None]) ** 2).sum(-1).min(1)
    got = bm.squared_distance_to_path(pts, path)
    assert np.all(got <= brute + 1e-12)
    np.testing.assert_allclose(got, brute, atol=1e-6)
    # the segments matter: a point midway between two waypoints is at distance 0
    assert bm.squared_distance_to_path(np.array([[0.5, 0.0]]), np.array([[0, 0], [1, 0]]))[0] == 0


def test_prior_is_uniform_and_selects_nothing():
    b = bm.prior(MODEL, 10)
    assert np.all(b == 0.5)
    assert not bm.estimate(b).any()


def test_update_is_higher_near_the_path_and_stays_a_probability():
    pts = np.stack(np.meshgrid(np.linspace(0, 1, 41), np.linspace(0, 1, 41)), -1).reshape(-1, 2)
    path = np.array([[0.2, 0.2], [0.5, 0.3], [0.6, 0.6]])
    b = bm.update(MODEL, bm.prior(MODEL, len(pts)), pts, path, scale=1.0)
    d = bm.squared_distance_to_path(pts, path)
    assert np.all((b > 0) & (b < 1))
    assert b[d < 1e-4].min() > 0.5 > b[d > 0.05].max()
    # monotone in the distance
    order = np.argsort(d)
    assert np.all(np.diff(b[order]) <= 1e-12)


def test_weight_one_is_the_bernoulli_normalisation_of_the_paper_update():
    model = bm.BeliefModel(weight=1.0)
    pts = RNG.uniform(0, 1, size=(50, 2))
    path = np.array([[0.1, 0.1], [0.9, 0.4]])
    b = RNG.uniform(0.05, 0.95, size=50)
    d = bm.squared_distance_to_path(pts, path)
    lik = np.exp(-model.gamma * d)
    expected = b * lik / (b * lik + (1 - b) * np.exp(-model.gamma * model.d0))
    np.testing.assert_allclose(bm.update(model, b, pts, path, 1.0), expected, rtol=1e-10)


def test_a_later_path_recovers_a_point_the_first_path_missed():
    pts = np.array([[0.9, 0.9]])
    b = bm.belief_after(
        MODEL, pts, [np.array([[0.0, 0.0], [0.1, 0.0]]), np.array([[0.9, 0.85], [0.9, 0.95]])], 1.0
    )
    assert b[0] > 0.5


def test_distances_are_measured_in_workspace_widths():
    pts = np.array([[0.05, 0.0]])
    path = np.array([[0.0, 0.0]])
    small = bm.update(MODEL, bm.prior(MODEL, 1), pts, path, scale=0.4)
    large = bm.update(MODEL, bm.prior(MODEL, 1), pts * 4, path, scale=1.6)
    np.testing.assert_allclose(small, large)


def test_calibration_error_and_shape_checks():
    assert bm.calibration_error(np.array([0.2, 0.9]), np.array([0, 1])) == pytest.approx(0.3)
    with pytest.raises(ValueError, match="expected shape"):
        bm.update(MODEL, np.zeros(3), np.zeros((2, 2)), np.zeros((2, 2)), 1.0)
    with pytest.raises(ValueError, match="weight"):
        bm.BeliefModel(weight=0.0)
