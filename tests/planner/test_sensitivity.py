"""The belief-model sensitivity run: settings and verdicts."""

from __future__ import annotations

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
