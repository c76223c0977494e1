"""Measures of an estimate against the ground truth: IoU, defined here once.

IoU = |S n R| / |S u R| of the selected points S and the reachable points R; an empty
selection scores 0 (it claims nothing, and so gets nothing right). Every form below
reduces to :func:`iou_from_counts`.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np


def iou_from_counts(n_both: int, n_selected: int, n_reachable: int) -> float:
    """IoU from ``|S n R|``, ``|S|`` and ``|R|``."""
    if n_both < 0 or n_both > min(n_selected, n_reachable):
        raise ValueError(
            f"|S n R| = {n_both} is impossible with |S| = {n_selected}, |R| = {n_reachable}"
        )
    union = n_selected + n_reachable - n_both
    if n_selected == 0 or union == 0:
        return 0.0
    return n_both / union


def iou(selected: np.ndarray, reachable: np.ndarray) -> float:
    """IoU of two boolean masks over the same points (any shape, equal shapes)."""
    s = np.asarray(selected, dtype=bool).ravel()
    r = np.asarray(reachable, dtype=bool).ravel()
    if s.shape != r.shape:
        raise ValueError(f"selected and reachable differ in shape: {s.shape} vs {r.shape}")
    return iou_from_counts(
        int(np.count_nonzero(s & r)), int(np.count_nonzero(s)), int(np.count_nonzero(r))
    )


def iou_of_indices(selected: Iterable[int], reachable: Iterable[int]) -> float:
    """IoU of two sets of point indices."""
    s, r = set(selected), set(reachable)
    return iou_from_counts(len(s & r), len(s), len(r))
