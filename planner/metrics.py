"""Measures of an estimate against the ground truth."""

from __future__ import annotations

import numpy as np


def iou(selected: np.ndarray, reachable: np.ndarray) -> float:
    """|S & R| / |S | R| over the same points; an empty selection scores 0."""
    s = np.asarray(selected, dtype=bool).ravel()
    r = np.asarray(reachable, dtype=bool).ravel()
    if s.shape != r.shape:
        raise ValueError(f"selected and reachable differ in shape: {s.shape} vs {r.shape}")
    union = np.count_nonzero(s | r)
    if not s.any() or union == 0:
        return 0.0
    return float(np.count_nonzero(s & r) / union)
