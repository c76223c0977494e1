"""Observation rows as the analysis takes them (participant x robot), made up for tests of
the analysis and its figures: each measure drawn by a function of the test's."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from app.services.analysis.analysis import LIKERT_ITEMS, ROBOTS

Draw = Callable[[np.random.Generator, str], float]  # (rng, condition) -> a value


def observation_rows(
    conditions: Sequence[str],
    n: int,
    *,
    iou: Draw,
    reward: Draw,
    likert: Callable[[np.random.Generator, str], int],
    seed: int = 3,
) -> list[dict[str, Any]]:
    """``n`` participants per condition, each with a row per robot, ids ``{condition}-{k}``."""
    rng = np.random.default_rng(seed)
    rows = []
    for c in conditions:
        for k in range(n):
            for robot in ROBOTS:
                row: dict[str, Any] = {
                    "participant_id": f"{c}-{k}",
                    "robot": robot,
                    "condition": c,
                    "iou": float(iou(rng, c)),
                    "reward": float(reward(rng, c)),
                }
                for item in LIKERT_ITEMS:
                    row[item] = int(likert(rng, c))
                rows.append(row)
    return rows
