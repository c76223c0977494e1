"""The adaptive condition's live planner: one participant's next demonstration, planned
from their own probes (docs/protocol.md, section 9).

This is the one deployed planner. The study server's solver processes
(``app.services.live_planner``) call :meth:`LivePlanner.plan` for every job, and
``python -m planner simulate adaptive`` (:mod:`planner.adaptive`) calls the same method
for every simulated person, with the same :class:`LiveSettings`; so what the
simulation reports is what a participant gets.

A plan of demonstration t of one robot:

1. the belief model is fitted to this person's probes, each given the demonstrations
   seen before it (:func:`planner.humanfit.fit`, the fast path: the parameters of
   ``LiveSettings.fit`` free, the planner's others and the lapse rate
   ``LiveSettings.lapse`` fixed, one start at the planner's values, no intervals);
2. the pair is chosen as the greedy selection does: among the pairs not shown yet, the
   one whose REMP trajectory under the fitted belief leaves the lowest sigma (the
   calibration error of the fitted belief against the ground truth). With a positive
   ``LiveSettings.candidates`` only that many pairs get a REMP solve: the ones whose
   static trajectory already leaves the lowest sigma (a screening that keeps the plan
   within the server's time budget), solved in that order;
3. the result is checked (target reached, joint limits, collisions).

A plan that fails (no candidate solved, a failed check, or the time ran out) has
``ok = False`` and a reason; its caller shows the pre-planned belief demonstration t
instead (the server's fallback, which the simulation applies the same way).

Time: the server passes wall-clock times, ``deadline`` (the budget) and
``search_until`` (a candidate after the first solved one is started only before it, so
that a plan that waited in a queue keeps its first solved candidate). The simulation
passes neither: every screened candidate is solved, so its results depend on the
simulated person's seed alone, and the budget's effect is the candidate count and the
fallback rule (docs/simulation.md, "Adaptive calibration in silico").
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planner import PlannerError
from planner.belief import (
    BeliefModel,
    prior,
    squared_distance_to_path,
    update_from_distances,
)
from planner.constraints import constraint_violation
from planner.humanfit import BOUNDS, FitError, fit, observe
from planner.remp import CONSTRAINT_TOLERANCE, TERMINAL_TOLERANCE
from planner.taskplan import Demo, Pair, Planner

__all__ = [
    "FITTED",
    "LIMIT_TOLERANCE",
    "LivePlan",
    "LivePlanner",
    "LiveRequest",
    "LiveSettings",
    "ProbeAnswers",
    "check",
]

FITTED = ("gamma", "weight", "d0")
"""The belief parameters a live fit may free."""

LIMIT_TOLERANCE = 1e-6


@dataclass(frozen=True)
class LiveSettings:
    """How the live planner fits and searches; the server's and the simulation's defaults.

    ``candidates``: pairs that get a REMP solve per plan (0: every pair not shown yet);
    ``fit``: the belief parameters fitted to the probes (the others at the planner's);
    ``lapse``: the answers' lapse rate the fit holds fixed (a few dozen answers of one
    person do not identify it beside gamma); ``gamma_bounds``: gamma's search box (beyond
    1e4 the belief's kernel overflows near a path, exp(gamma d0), and the fit sees NaNs).
    """

    candidates: int = 3
    fit: tuple[str, ...] = ("gamma",)
    lapse: float = 0.05
    gamma_bounds: tuple[float, float] = (1.0, 1e4)

    def __post_init__(self) -> None:
        if self.candidates < 0:
            raise PlannerError(f"candidates: expected >= 0, got {self.candidates}")
        if not self.fit:
            raise PlannerError("fit: expected at least one parameter")
        bad = sorted(set(self.fit) - set(FITTED))
        if bad:
            raise PlannerError(f"fit: unknown parameter(s) {bad}; use {', '.join(FITTED)}")
        if not 0.0 < self.lapse < 1.0:
            raise PlannerError(f"lapse: expected in (0, 1), got {self.lapse}")
        lo, hi = self.gamma_bounds
        if not 0.0 < lo < hi:
            raise PlannerError(f"gamma_bounds: expected 0 < low < high, got {self.gamma_bounds}")

    def to_dict(self) -> dict[str, Any]:
        return {
            "candidates": self.candidates,
            "fit": list(self.fit),
            "lapse": self.lapse,
            "gamma_bounds": list(self.gamma_bounds),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> LiveSettings:
        """The settings of :meth:`to_dict` (missing keys: the defaults)."""
        unknown = sorted(set(data) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise PlannerError(f"live settings: unknown key(s) {unknown}")
        fields: dict[str, Any] = dict(data)
        if "fit" in fields:
            fields["fit"] = tuple(fields["fit"])
        if "gamma_bounds" in fields:
            lo, hi = fields["gamma_bounds"]
            fields["gamma_bounds"] = (float(lo), float(hi))
        if "candidates" in fields:
            fields["candidates"] = int(fields["candidates"])
        return cls(**fields)


@dataclass(frozen=True)
class ProbeAnswers:
    """One probe: ``answers`` (M,) bool at the query points, True = "reachable", given
    after the first ``seen`` demonstrations."""

    seen: int
    answers: np.ndarray


@dataclass(frozen=True)
class LiveRequest:
    """What a plan of the next demonstration knows of one person and robot.

    ``paths``: the end-effector paths (K, 2) of the demonstrations shown, in order;
    ``shown``: their (start configuration (n_q,), target (2,)), in the same order;
    ``points``: the query points (M, 2); ``probes``: the probes answered so far.
    """

    paths: Sequence[np.ndarray]
    shown: Sequence[tuple[np.ndarray, np.ndarray]]
    points: np.ndarray
    probes: Sequence[ProbeAnswers]


@dataclass
class LivePlan:
    """A plan's outcome. ``belief``: the fitted belief's record; ``plan``: the search's
    (candidates, each solved one's sigma and seconds, where it stopped, the NLPs compiled,
    and when found the pair, its sigma and the sigma before); ``demo``, ``checks``: the
    chosen demonstration and its checks (None when no candidate was solved)."""

    ok: bool
    reason: str | None
    model: BeliefModel
    belief: dict[str, Any]
    plan: dict[str, Any]
    solver_seconds: float
    demo: Demo | None = None
    checks: dict[str, Any] | None = None
    seconds: float = 0.0

    def record(self) -> dict[str, Any]:
        """The JSON-ready record the server stores with a planned demonstration."""
        out: dict[str, Any] = {
            "ok": self.ok,
            "belief": self.belief,
            "solver_seconds": self.solver_seconds,
            "plan": self.plan,
        }
        if self.reason is not None:
            out["reason"] = self.reason
        if self.demo is not None:
            out["solver"] = self.demo.result.solver_stats()
            out["checks"] = self.checks
        return out


def check(planner: Planner, q: np.ndarray, ee: np.ndarray, target: np.ndarray) -> dict[str, Any]:
    """The checks a planned demonstration passes before it is served."""
    robot = planner.robot
    lo, hi = robot.limit_arrays()
    target_error = float(np.linalg.norm(ee[-1] - target))
    limit_excess = float(max(np.max(lo - q), np.max(q - hi), 0.0))
    # constraint_violation covers the joint limits and, for the PR2, the tool plane,
    # the table and the body: the planner's collision model.
    violation = float(np.max(constraint_violation(robot, q[1:])))
    out = {
        "target_reached": target_error <= TERMINAL_TOLERANCE,
        "target_error_m": target_error,
        "joint_limits": limit_excess <= LIMIT_TOLERANCE,
        "collision_free": violation <= CONSTRAINT_TOLERANCE,
        "constraint_violation": violation,
    }
    out["passed"] = bool(out["target_reached"] and out["joint_limits"] and out["collision_free"])
    return out


@dataclass
class LivePlanner:
    """One robot's warm live planner: its :class:`Planner` (the config's belief model as
    the planner's own), every pair's static solution and its normalised squared distance
    to every grid node (the screening's only geometry, the same for everyone), and a
    bounded cache of the demonstrations' distances (a person's demonstrations come back
    in each of their plans, and the first, belief's, in everyone's)."""

    planner: Planner
    path_cache: int = 256  # entries of 4,131 floats (A, B) at most: 8.5 MB
    static_d: dict[Pair, np.ndarray] = field(default_factory=dict, init=False)
    _path_d: dict[bytes, np.ndarray] = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        for pair in self.planner.pairs:
            static = self.planner.static_for(pair)  # every pair's static solution: warm starts
            if static.success:
                self.static_d[pair] = self.distances(static.ee)

    def distances(self, path: np.ndarray) -> np.ndarray:
        """The path's normalised squared distance to every grid node, (n_grid,), read-only."""
        path = np.ascontiguousarray(path, dtype=float)
        key = path.tobytes()
        found = self._path_d.get(key)
        if found is None:
            scale = self.planner.robot.workspace_scale
            found = squared_distance_to_path(self.planner.gt.points, path) / scale**2
            found.flags.writeable = False
            if len(self._path_d) >= self.path_cache:
                del self._path_d[next(iter(self._path_d))]  # the oldest first
            self._path_d[key] = found
        return found

    def pair_of(self, start_q: Any, target: Any) -> Pair | None:
        """The (start, target) pair of a demonstration shown, if it is one of S x G."""
        planner = self.planner
        scale = planner.robot.workspace_scale
        start_q, target = np.asarray(start_q, dtype=float), np.asarray(target, dtype=float)
        if start_q.shape != planner.starts.shape[1:] or target.shape != (2,):
            return None
        ds = np.linalg.norm(planner.starts - start_q, axis=1)
        dg = np.linalg.norm(planner.targets - target, axis=1) / scale
        s, g = int(np.argmin(ds)), int(np.argmin(dg))
        return (s, g) if ds[s] < 1e-3 and dg[g] < 1e-3 else None

    def fit(
        self, request: LiveRequest, settings: LiveSettings
    ) -> tuple[BeliefModel, dict[str, Any]]:
        """The belief fitted to the request's probes and its record (the planner's own
        model, with the reason, when nothing can be fitted)."""
        model = self.planner.model
        scale = self.planner.robot.workspace_scale
        points = np.asarray(request.points, dtype=float)
        paths = [np.asarray(p, dtype=float) for p in request.paths]
        blocks = [
            observe(paths[: p.seen], points, scale, np.asarray(p.answers, dtype=bool))
            for p in request.probes
        ]
        own = {k: float(getattr(model, k)) for k in FITTED}
        fixed: dict[str, float] = {"lapse": settings.lapse}
        if model.KIND == "mixture":
            fixed.update({k: own[k] for k in ("weight", "d0") if k not in settings.fit})
        free = [k for k in settings.fit if model.KIND == "mixture" or k == "gamma"]
        summary: dict[str, Any] = {
            "kind": model.KIND,
            "prior": model.prior,
            "planner": own,
            "fixed": fixed,
            "n_probes": len(blocks),
            "n_answers": int(sum(b.n_points for b in blocks)),
        }
        bounds = {"gamma": settings.gamma_bounds, **{k: BOUNDS[k] for k in free if k != "gamma"}}
        try:
            result = fit(
                blocks,
                kind=model.KIND,
                prior=model.prior,
                fixed=fixed,
                start={k: own[k] for k in free},
                n_starts=1,
                intervals=False,
                bounds=bounds,
            )
        except FitError as exc:
            summary.update(fitted=False, note=str(exc))
            return model, summary
        fitted = result.model()
        summary.update(
            fitted=True,
            parameters={k: float(getattr(fitted, k)) for k in FITTED},
            log_likelihood=result.log_likelihood,
            converged=result.converged,
            seconds=result.seconds,
        )
        return fitted, summary

    def plan(
        self,
        request: LiveRequest,
        settings: LiveSettings | None = None,
        *,
        deadline: float | None = None,
        search_until: float | None = None,
        model: BeliefModel | None = None,
        clock: Callable[[], float] = time.time,
    ) -> LivePlan:
        """The next demonstration for the request's person (the module's docstring).

        ``deadline``, ``search_until``: wall-clock times on ``clock`` (None: no limit);
        ``model``: plan under this belief model instead of fitting one (the simulation's
        oracle, told the person's true model).
        """
        t0 = time.perf_counter()
        settings = settings or LiveSettings()
        paths = [np.asarray(p, dtype=float) for p in request.paths]
        if model is None:
            model, belief = self.fit(request, settings)
        else:
            belief = {
                "kind": model.KIND,
                "prior": model.prior,
                "fitted": False,
                "given": {k: float(getattr(model, k)) for k in FITTED},
            }
        mine = dataclasses.replace(self.planner, model=model, failures=[])
        mine.begin()
        used = {self.pair_of(s, g) for s, g in request.shown}
        candidates = [pair for pair in mine.pairs if pair not in used and pair in self.static_d]
        # The fitted belief on the grid after the demonstrations shown, then each
        # candidate's sigma after its static path (the screening), from distances
        # computed once.
        truth = mine.gt.flat.astype(float)
        before = prior(model, len(truth))
        for path in paths:
            before = update_from_distances(model, before, self.distances(path))

        def sigma_after(d: np.ndarray) -> float:
            return float(np.abs(update_from_distances(model, before, d) - truth).sum())

        screened = sorted((sigma_after(self.static_d[pair]), pair) for pair in candidates)
        chosen = screened[: settings.candidates] if settings.candidates > 0 else screened
        best: tuple[float, Pair, Demo] | None = None
        solver_seconds = 0.0
        tried: list[dict[str, Any]] = []
        stopped = None
        for _, pair in chosen:
            now = clock()
            if deadline is not None and now > deadline:
                stopped = "budget"
                break
            if best is not None and search_until is not None and now > search_until:
                stopped = "search time"  # a plan that waited in the queue keeps its first
                break
            demo = mine.demo(pair, paths, "belief")
            if demo is None:
                tried.append({"pair": list(pair), "failed": mine.failures[-1]})
                continue
            solver_seconds += demo.result.seconds
            sigma = sigma_after(self.distances(demo.path))
            tried.append({"pair": list(pair), "sigma": sigma, "seconds": demo.result.seconds})
            if best is None or sigma < best[0]:
                best = (sigma, pair, demo)
        record: dict[str, Any] = {
            "candidates": len(candidates),
            "solved": tried,
            "screened": len(chosen),
            "stopped": stopped,
            "compiled": list(mine.remp.compiled),
        }
        out = LivePlan(False, None, model, belief, record, solver_seconds)
        if best is None:
            out.reason = "no candidate pair could be planned"
            if tried == [] and chosen:
                out.reason = "the time budget ran out before a solve"
            out.seconds = time.perf_counter() - t0
            return out
        sigma, pair, demo = best
        result = demo.result
        record.update(
            pair=list(pair), sigma=sigma, sigma_before=float(np.abs(before - truth).sum())
        )
        out.demo = demo
        out.checks = check(mine, result.q, result.ee, demo.target)
        if out.checks["passed"]:
            out.ok = True
        else:
            failed = [
                k for k in ("target_reached", "joint_limits", "collision_free") if not out.checks[k]
            ]
            out.reason = f"failed its checks: {', '.join(failed)}"
        out.seconds = time.perf_counter() - t0
        return out
