"""Power by simulation: repeated in-process pilots (``pilot.simulate_observations``, no
HTTP) at the target N per condition, each analysed exactly as the real data; the power of
a test is the share of runs in which it reached p < alpha (Holm-adjusted p for the pairs).
A test that is undefined in a run counts as not significant in that run.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from app.services.analysis.analysis import CORRELATIONS, MEASURES, analyse
from app.services.analysis.simulated import PilotModel, simulate_observations
from app.vocabulary import CONDITIONS
from planner.stimuli import Bundle

# What one request may simulate, in runs x (N per condition + 150): a run costs about
# 0.25 s plus 1.6 ms per participant per condition on the 2-core benchmark machine, so a
# request takes at most about 10 s (measured: 2.8 s at N = 2, 11 s at 200, 9 s at 2000).
# Longer estimates belong to ``python -m app power``.
REQUEST_BUDGET = 6000
# The largest N per condition a request may simulate (one run of it takes about 3.5 s).
MAX_N_PER_CONDITION = 2000


def runs_that_fit(n_per_condition: int) -> int:
    """How many runs at ``n_per_condition`` one request (API or dashboard) may simulate."""
    return max(1, REQUEST_BUDGET // (n_per_condition + 150))


class PowerRequestError(ValueError):
    """A power request the server will not simulate; ``field`` names the parameter."""

    def __init__(self, field: str, message: str, kind: str = "value_error") -> None:
        super().__init__(message)
        self.field = field
        self.message = message
        self.kind = kind


def plan_request(
    n_per_condition: int | None, runs: int | None, target: int | None
) -> tuple[int, int]:
    """The ``(n, runs)`` one request (API or dashboard) simulates: N per condition defaults
    to the study's target, runs to 20 or as many as fit in a request; a request that asks
    for more than fits is refused, pointing to ``python -m app power``."""
    n = n_per_condition or target
    if n is None:
        raise PowerRequestError(
            "n_per_condition", "no target N per condition is set; pass n_per_condition", "missing"
        )
    if not 2 <= n <= MAX_N_PER_CONDITION:
        raise PowerRequestError(
            "n_per_condition",
            f"N = {n} per condition is outside 2..{MAX_N_PER_CONDITION}; "
            "for other sizes use `python -m app power`",
        )
    fit = runs_that_fit(n)
    if runs is None:
        return n, min(20, fit)
    if not 1 <= runs <= 100:
        raise PowerRequestError("runs", "runs must be between 1 and 100")
    if runs > fit:
        raise PowerRequestError(
            "runs",
            f"at most {fit} runs fit in a request at N = {n} per condition; "
            f"use `python -m app power --n-per-condition {n} --runs {runs}` for more",
        )
    return n, runs


def _significant(result: Mapping[str, Any], alpha: float) -> dict[str, bool]:
    out: dict[str, bool] = {}
    for measure in MEASURES:
        test = result["tests"][measure]
        p = test["kruskal"]["p"]
        out[f"{measure}.kruskal"] = p is not None and p < alpha
        for key in test["pairwise"]:
            p_holm = test["pairwise"][key]["p_holm"]
            out[f"{measure}.{key}"] = p_holm is not None and p_holm < alpha
    for key in CORRELATIONS:
        p = result["correlations"][key]["p"]
        out[f"correlation.{key}"] = p is not None and p < alpha
    return out


def estimate_power(
    bundle: Bundle,
    n_per_condition: int,
    runs: int = 100,
    alpha: float = 0.05,
    seed: int = 0,
    model: PilotModel | None = None,
    conditions: Sequence[str] = CONDITIONS,
) -> dict[str, Any]:
    """P(p < alpha) per test over ``runs`` simulated studies of ``n_per_condition``.

    ``conditions`` may add ``adaptive`` (a four-condition design): its simulated
    participants are shown belief's demonstrations, i.e. the estimate assumes no effect of
    adaptation over belief (what live planning adds cannot be simulated in process), so
    the adaptive pairs' power is the power to detect the other conditions' differences
    with four groups and the stricter Holm correction."""
    if n_per_condition < 1 or runs < 1:
        raise ValueError("n_per_condition and runs must be positive")
    rng = np.random.default_rng(seed)
    started = time.perf_counter()
    hits: dict[str, int] = {}
    for _ in range(runs):
        rows, people = simulate_observations(bundle, n_per_condition, rng, model, conditions)
        result = analyse(rows, people, conditions=tuple(conditions))
        for key, significant in _significant(result, alpha).items():
            hits[key] = hits.get(key, 0) + int(significant)
    power = {key: count / runs for key, count in hits.items()}
    # Monte Carlo standard error of each estimate: sqrt(p (1 - p) / runs).
    return {
        "n_per_condition": n_per_condition,
        "runs": runs,
        "alpha": alpha,
        "seed": seed,
        "conditions": list(conditions),
        "power": power,
        "monte_carlo_se": {k: float(np.sqrt(v * (1 - v) / runs)) for k, v in power.items()},
        "seconds": time.perf_counter() - started,
    }
