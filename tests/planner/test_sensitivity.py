"""The belief-model sensitivity run: settings and verdicts."""

from __future__ import annotations

import numpy as np

from planner import belief as bm
from planner.sensitivity import settings, verdicts


# -- sensitivity -----------------------------------------------------------------------------
def test_sensitivity_settings_and_verdicts():
    labels = settings(bm.BeliefModel())
    assert list(labels) == [
        "base",
        "weight=0.25",
        "weight=0.75",
        "weight=0.9",
        "d0=0.005",
        "d0=0.02",
        "noisy_or",
    ]
    assert labels["d0=0.005"].d0 == 0.005 and labels["weight=0.9"].weight == 0.9
    assert labels["noisy_or"].KIND == "noisy_or"
    row = {
        "belief": {"iou": 0.8, "reward": 1.0},
        "static": {"iou": 0.5, "reward": 1.2},
        "traversal": {"iou": 0.6, "reward": 0.9},
    }
    v = verdicts(row)
    assert v["iou_order"] and not v["reward_order"]
    assert v["reward_belief>traversal"] and not v["reward_belief>static"]


def test_last_only_measures_equal_the_last_entry():
    from planner.game import GameObject
    from planner.simulation import Scene, measures_after_each

    xs = np.linspace(0.0, 1.0, 11)
    grid = np.array([[x, y] for x in xs for y in xs])
    objects = (
        GameObject("a", 0.1, 0.5, "red", True),
        GameObject("b", 0.3, 0.2, "blue", True),
        GameObject("c", 0.9, 0.5, "green", False),
        GameObject("d", 0.8, 0.8, "yellow", False),
    )
    queries = np.array([[0.25, 0.5], [0.75, 0.5]])
    scene = Scene(
        "toy", grid, grid[:, 0] < 0.5, queries, queries[:, 0] < 0.5, objects, 1.0, (objects,)
    )
    paths = [np.array([[0.1, 0.1], [0.1, 0.9]]), np.array([[0.4, 0.9], [0.4, 0.1]])]
    for model in (bm.BeliefModel(), bm.NoisyOrModel()):
        full = measures_after_each(scene, model, paths, 0.5)
        last = measures_after_each(scene, model, paths, 0.5, last_only=True)
        assert {k: v[-1:] for k, v in full.items()} == last
