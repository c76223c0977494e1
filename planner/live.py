"""The adaptive condition's live planner: one participant's next demonstration, planned
from their own probes (docs/protocol.md, section 9).

This is the one deployed planner. The study server's solver processes
(``app.services.adaptive.live_planner``) call :meth:`LivePlanner.plan` for every job, and
``python -m planner simulate adaptive`` (:mod:`planner.adaptive`) calls the same method
for every simulated person, with the same :class:`LiveSettings`; so what the
simulation reports is what a participant gets.

Built once per process, a :class:`LivePlanner` runs the planner's own greedy belief plan
(the bundle's belief condition) and keeps, for every step, every pair's trajectory that
the greedy selection weighed: the pre-planned candidates. A plan of demonstration t of
one robot then:

1. fits the belief model to this person's probes, each given the demonstrations seen
   before it: the parameters of ``LiveSettings.fit`` (gamma) free, the planner's others
   fixed; the maximum of the answers' likelihood under the threshold reader ("reachable"
   exactly where the belief is above 0.5, each answer flipped with the lapse rate) plus a
   normal prior around the planner's values, on a grid (:meth:`LivePlanner.fit`);
2. chooses the pair as the greedy selection does, under the fitted belief: the
   calibration error sigma (of the fitted belief against the ground truth) after each
   unused pair's pre-planned trajectory of step t screens the pairs; the best of those
   trajectories, and the pre-planned belief demonstration t, are candidates at no solve;
   the ``LiveSettings.candidates`` best-screened pairs get a REMP solve under the fitted
   belief, each warm-started from its pre-planned trajectory (as the greedy selection
   warm-starts a pair from its previous step's); the lowest sigma wins (a solve must beat
   the candidate in hand by more than :data:`SIGMA_GAIN`);
3. checks the result (target reached, joint limits, collisions).

Told the planner's own model after belief's demonstrations, it plans belief's: the
control case costs nothing. A plan that fails (no candidate, a failed check) has
``ok = False`` and a reason; its caller shows the pre-planned belief demonstration t
instead (the server's fallback, which the simulation applies the same way).

Time: the server passes wall-clock times, ``deadline`` (the budget) and
``search_until`` (once a candidate is in hand, a solve is started only before it, so
that a plan that waited in a queue keeps what it has). The simulation passes neither:
every screened candidate is solved, so its results depend on the simulated person's seed
alone, and the budget's effect is the candidate count and the fallback rule
(docs/simulation.md, "Adaptive calibration in silico").
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planner import PlannerError
from planner.belief import (
    BeliefModel,
    make_model,
    prior,
    squared_distance_to_path,
    update_from_distances,
)
from planner.constraints import constraint_violation
from planner.humanfit import path_distances
from planner.remp import CONSTRAINT_TOLERANCE, TERMINAL_TOLERANCE, RempResult
from planner.taskplan import Demo, Pair, Planner, greedy

__all__ = [
    "FITTED",
    "LIMIT_TOLERANCE",
    "LivePlan",
    "LivePlanner",
    "LiveRequest",
    "LiveSettings",
    "PrePlanned",
    "ProbeAnswers",
    "RESPONSES",
    "check",
]

FITTED = ("gamma", "weight", "d0")
"""The belief parameters a live fit may free."""

LIMIT_TOLERANCE = 1e-6
PREPLANNED = "pre-planned"  # the solver status of a plan that chose the pre-planned demo
# A solve replaces the candidate in hand only if it lowers sigma (a sum over thousands of
# grid nodes) by more than this: re-solved from its own pre-planned trajectory under the
# same belief, a pair's solution moves by the solver's tolerance, and the pre-planned one
# (belief's own demonstration in the control case) is kept.
SIGMA_GAIN = 1e-3


RESPONSES = ("threshold", "bernoulli")
"""How the fit reads an answer: ``threshold``, "reachable" exactly where the belief is above
0.5 (as the estimate is scored), each answer flipped with the lapse rate; ``bernoulli``,
"reachable" with probability (1 - lapse) b + lapse / 2 (section 8's response model)."""


@dataclass(frozen=True)
class LiveSettings:
    """How the live planner fits and searches; the server's and the simulation's defaults.

    ``candidates``: pairs that get a REMP solve per plan (0: every pair not shown yet);
    ``fit``: the belief parameters fitted to the probes (the others at the planner's);
    ``response``: how the fit reads an answer (:data:`RESPONSES`); ``lapse``: the answers'
    lapse rate the fit holds fixed (a few dozen answers of one person do not identify it
    beside gamma); ``prior_sd``: the fit's prior, each fitted parameter normal on its
    transformed scale (log gamma, logit weight, log d0) around the planner's value with
    this standard deviation (0.7: a factor of 2 for gamma); it decides between values the
    answers do not tell apart, so that few probes leave the fit at the planner's;
    ``gamma_bounds``: gamma's search box; ``preplanned``: the pre-planned trajectories
    screen the pairs, warm-start their solves and compete at no solve (False: the static
    trajectories screen, and the solves start from them).
    """

    candidates: int = 3
    fit: tuple[str, ...] = ("gamma",)
    response: str = "threshold"
    lapse: float = 0.05
    prior_sd: float = 0.7
    gamma_bounds: tuple[float, float] = (1.0, 1e4)
    preplanned: bool = True

    def __post_init__(self) -> None:
        if self.candidates < 0:
            raise PlannerError(f"candidates: expected >= 0, got {self.candidates}")
        if not self.fit:
            raise PlannerError("fit: expected at least one parameter")
        bad = sorted(set(self.fit) - set(FITTED))
        if bad:
            raise PlannerError(f"fit: unknown parameter(s) {bad}; use {', '.join(FITTED)}")
        if self.response not in RESPONSES:
            raise PlannerError(
                f"response: expected one of {list(RESPONSES)}, got {self.response!r}"
            )
        if not 0.0 < self.lapse < 1.0:
            raise PlannerError(f"lapse: expected in (0, 1), got {self.lapse}")
        if not self.prior_sd > 0.0:
            raise PlannerError(f"prior_sd: expected > 0, got {self.prior_sd}")
        lo, hi = self.gamma_bounds
        if not 0.0 < lo < hi:
            raise PlannerError(f"gamma_bounds: expected 0 < low < high, got {self.gamma_bounds}")

    def to_dict(self) -> dict[str, Any]:
        return {
            "candidates": self.candidates,
            "fit": list(self.fit),
            "response": self.response,
            "lapse": self.lapse,
            "prior_sd": self.prior_sd,
            "gamma_bounds": list(self.gamma_bounds),
            "preplanned": self.preplanned,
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
class PrePlanned:
    """The pre-planned belief demonstration of this step (what a failed plan falls back
    to): its end-effector path ``ee`` (K, 2), joint path ``q`` (K, n_q), start and target."""

    ee: np.ndarray
    q: np.ndarray
    start_q: np.ndarray
    target: np.ndarray


@dataclass(frozen=True)
class LiveRequest:
    """What a plan of the next demonstration knows of one person and robot.

    ``paths``: the end-effector paths (K, 2) of the demonstrations shown, in order;
    ``shown``: their (start configuration (n_q,), target (2,)), in the same order;
    ``points``: the query points (M, 2); ``probes``: the probes answered so far;
    ``planned``: the pre-planned belief demonstration of this step, if known.
    """

    paths: Sequence[np.ndarray]
    shown: Sequence[tuple[np.ndarray, np.ndarray]]
    points: np.ndarray
    probes: Sequence[ProbeAnswers]
    planned: PrePlanned | None = None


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


# -- the fit ------------------------------------------------------------------------------

# Each fitted parameter is searched on its transformed scale (log gamma, log d0, logit
# weight): a coarse grid over the whole box, then a fine one around the coarse maximum.
_COARSE, _FINE = 0.25, 0.05
_BOXES = {"weight": (0.02, 0.98), "d0": (1e-3, 0.1)}


def _to_z(name: str, value: np.ndarray | float) -> np.ndarray:
    v = np.asarray(value, dtype=float)
    return np.asarray(np.log(v) if name != "weight" else np.log(v) - np.log1p(-v))


def _from_z(name: str, z: np.ndarray) -> np.ndarray:
    return np.asarray(np.exp(z) if name != "weight" else 1.0 / (1.0 + np.exp(-z)))


@dataclass(frozen=True)
class _Answers:
    """A person's probes stacked: ``d`` (T_max, P) the normalised squared distance of each
    answer's point to each demonstration seen before it (``mask`` 1 where seen), and
    ``yes`` (P,) whether the answer said "reachable"."""

    d: np.ndarray
    mask: np.ndarray
    yes: np.ndarray


def _answers(request: LiveRequest, scale: float) -> _Answers:
    points = np.asarray(request.points, dtype=float)
    paths = [np.asarray(p, dtype=float) for p in request.paths]
    t_max = max((p.seen for p in request.probes), default=0)
    ds, masks, yes = [], [], []
    for p in request.probes:
        d = np.zeros((t_max, len(points)))
        d[: p.seen] = path_distances(paths[: p.seen], points, scale)
        mask = np.zeros_like(d)
        mask[: p.seen] = 1.0
        ds.append(d)
        masks.append(mask)
        yes.append(np.asarray(p.answers, dtype=bool).reshape(len(points)))
    if not ds:
        return _Answers(np.zeros((0, 0)), np.zeros((0, 0)), np.zeros(0, dtype=bool))
    return _Answers(np.hstack(ds), np.hstack(masks), np.concatenate(yes))


def _log_odds(
    kind: str, prior_b: float, values: Mapping[str, np.ndarray], a: _Answers
) -> np.ndarray:
    """logit b at every answer's point under each of C parameter sets (``values``: (C,)
    arrays of gamma, weight, d0); (C, P)."""
    gamma = values["gamma"][:, None, None]
    d = a.d[None]
    if kind == "noisy_or":
        log_1k = np.log(-np.expm1(-np.maximum(gamma * d, 1e-300)))  # log (1 - k)
        s = np.sum(log_1k * a.mask[None], axis=1)  # log (1 - b)
        return np.asarray(np.log(-np.expm1(np.minimum(s, -1e-300))) - s)
    w = values["weight"][:, None, None]
    d0 = values["d0"][:, None, None]
    with np.errstate(divide="ignore"):  # w = 1: log(1 - w) = -inf, the paper's update
        ell = np.logaddexp(np.log(w) - gamma * (d - d0), np.log1p(-w))
    return np.asarray(math.log(prior_b / (1.0 - prior_b)) + np.sum(ell * a.mask[None], axis=1))


def _log_likelihood(x: np.ndarray, yes: np.ndarray, response: str, lapse: float) -> np.ndarray:
    """(C,): the answers' log-likelihood under each parameter set's log-odds ``x`` (C, P)."""
    if response == "threshold":
        agree = (x > 0.0) == yes[None]
        return np.where(agree, math.log1p(-lapse / 2.0), math.log(lapse / 2.0)).sum(axis=1)
    log_b, log_1b = -np.logaddexp(0.0, -x), -np.logaddexp(0.0, x)
    log_p = np.logaddexp(math.log(lapse / 2.0), math.log1p(-lapse) + log_b)
    log_q = np.logaddexp(math.log(lapse / 2.0), math.log1p(-lapse) + log_1b)
    return np.where(yes[None], log_p, log_q).sum(axis=1)


@dataclass
class LivePlanner:
    """One robot's warm live planner, built once per process.

    It holds its :class:`Planner` (the config's belief model as the planner's own), every
    pair's static solution, and, with ``steps``, the planner's own greedy belief plan of
    that many demonstrations with every pair's trajectory at every step (the pre-planned
    candidates: the trajectories the greedy selection weighed, under the planner's belief
    after belief's demonstrations, the first of which every adaptive person sees too);
    each with its normalised squared distance to every grid node, computed once and the
    same for everyone. A bounded cache keeps the shown demonstrations' distances (a
    person's demonstrations come back in each of their plans).
    """

    planner: Planner
    steps: int = 0
    path_cache: int = 256  # entries of 4,131 floats (A, B) at most: 8.5 MB
    static_d: dict[Pair, np.ndarray] = field(default_factory=dict, init=False)
    table: list[dict[Pair, Demo]] = field(default_factory=list, init=False, repr=False)
    table_d: list[dict[Pair, np.ndarray]] = field(default_factory=list, init=False, repr=False)
    table_pairs: list[Pair] = field(default_factory=list, init=False)
    _path_d: dict[bytes, np.ndarray] = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        for pair in self.planner.pairs:
            static = self.planner.static_for(pair)  # every pair's static solution: warm starts
            if static.success:
                self.static_d[pair] = self._geometry(static.ee)
        if self.steps > 0:
            demos = greedy(self.planner, self.steps, "belief", self.table)
            self.table_pairs = [d.pair for d in demos if d.pair is not None]
            self.table_d = [
                {pair: self._geometry(demo.path) for pair, demo in step.items()}
                for step in self.table
            ]
            self.planner.begin()

    def _geometry(self, path: np.ndarray) -> np.ndarray:
        scale = self.planner.robot.workspace_scale
        d = squared_distance_to_path(self.planner.gt.points, np.asarray(path, dtype=float))
        d /= scale**2
        d.flags.writeable = False
        return d

    def distances(self, path: np.ndarray) -> np.ndarray:
        """The path's normalised squared distance to every grid node, (n_grid,), read-only."""
        path = np.ascontiguousarray(path, dtype=float)
        key = path.tobytes()
        found = self._path_d.get(key)
        if found is None:
            found = self._geometry(path)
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
        model, with the reason, when there is nothing to fit).

        The maximum of the answers' log-likelihood (``settings.response``) plus the log of
        the prior (``settings.prior_sd``), over a grid on each fitted parameter's
        transformed scale that holds the planner's value: a coarse grid over the whole box,
        then a fine one around its maximum. The threshold likelihood is a step function
        of the parameters, which a grid handles and a gradient does not; where the answers
        do not tell values apart, the prior keeps the fit at the planner's.
        """
        t0 = time.perf_counter()
        model = self.planner.model
        own = {k: float(getattr(model, k)) for k in FITTED}
        free = [k for k in settings.fit if model.KIND == "mixture" or k == "gamma"]
        fixed: dict[str, float] = {"lapse": settings.lapse}
        if model.KIND == "mixture":
            fixed.update({k: own[k] for k in ("weight", "d0") if k not in free})
        answers = _answers(request, self.planner.robot.workspace_scale)
        summary: dict[str, Any] = {
            "kind": model.KIND,
            "prior": model.prior,
            "planner": own,
            "fixed": fixed,
            "n_probes": len(request.probes),
            "n_answers": int(answers.yes.size),
            "method": "grid",
            "response": settings.response,
            "prior_sd": settings.prior_sd,
        }
        if answers.yes.size == 0:
            summary.update(fitted=False, note="no answers to fit")
            return model, summary
        box = {"gamma": settings.gamma_bounds, **_BOXES}
        z_box = {k: (float(_to_z(k, box[k][0])), float(_to_z(k, box[k][1]))) for k in free}
        # the grid's anchor and the prior's centre: the planner's value, or the box's
        # nearest edge for a value outside it (a weight of 1)
        z_own = {k: float(_to_z(k, min(max(own[k], box[k][0]), box[k][1]))) for k in free}

        def score(axes: Mapping[str, np.ndarray]) -> tuple[dict[str, float], float, float]:
            mesh = np.meshgrid(*(axes[k] for k in free), indexing="ij")
            z = {k: m.ravel() for k, m in zip(free, mesh, strict=True)}
            values = {k: np.full(z[free[0]].shape, own[k]) for k in FITTED}
            # the planner's own value exactly where the grid holds it (the grid is anchored
            # there; exp(log 300) is not 300 to the last bit)
            values.update({k: np.where(z[k] == z_own[k], own[k], _from_z(k, z[k])) for k in free})
            ll = _log_likelihood(
                _log_odds(model.KIND, model.prior, values, answers),
                answers.yes,
                settings.response,
                settings.lapse,
            )
            lp = np.zeros_like(ll)
            for k in free:
                lp -= 0.5 * ((z[k] - z_own[k]) / settings.prior_sd) ** 2
            i = int(np.argmax(ll + lp))
            return {k: float(z[k][i]) for k in free}, float(ll[i]), float(ll[i] + lp[i])

        def axis(k: str, centre: float, step: float, lo: float, hi: float) -> np.ndarray:
            below = np.arange(centre, lo - 1e-12, -step)[::-1]
            above = np.arange(centre + step, hi + 1e-12, step)
            return np.concatenate([below, above])

        coarse, _, _ = score({k: axis(k, z_own[k], _COARSE, *z_box[k]) for k in free})
        best, ll, lpost = score(
            {
                k: axis(
                    k,
                    coarse[k],
                    _FINE,
                    max(z_box[k][0], coarse[k] - _COARSE),
                    min(z_box[k][1], coarse[k] + _COARSE),
                )
                for k in free
            }
        )
        fields = {k: own[k] for k in ("gamma", "weight", "d0")}
        fields.update(
            {
                k: own[k] if best[k] == z_own[k] else float(_from_z(k, np.asarray(best[k])))
                for k in free
            }
        )
        if model.KIND == "mixture":
            fitted = make_model(model.KIND, prior=model.prior, **fields)
        else:
            fitted = make_model(model.KIND, prior=model.prior, gamma=fields["gamma"])
        summary.update(
            fitted=True,
            parameters={k: float(getattr(fitted, k)) for k in FITTED},
            log_likelihood=ll,
            log_posterior=lpost,
            seconds=time.perf_counter() - t0,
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
        # A copy with the fitted model and warm starts of its own.
        mine = dataclasses.replace(self.planner, model=model, failures=[], _belief_previous={})
        used = {self.pair_of(s, g) for s, g in request.shown}
        t = len(paths)
        pool = self.table[t] if settings.preplanned and t < len(self.table) else {}
        pool_d = self.table_d[t] if pool else {}
        candidates = [
            pair
            for pair in mine.pairs
            if pair not in used and (pair in self.static_d or pair in pool)
        ]
        # The fitted belief on the grid after the demonstrations shown, then each
        # candidate's sigma after its pre-planned trajectory of this step, or else its
        # static one (the screening), from distances computed once.
        truth = mine.gt.flat.astype(float)
        before = prior(model, len(truth))
        for path in paths:
            before = update_from_distances(model, before, self.distances(path))

        def sigma_after(d: np.ndarray) -> float:
            return float(np.abs(update_from_distances(model, before, d) - truth).sum())

        screened = sorted(
            (sigma_after(pool_d[pair] if pair in pool else self.static_d[pair]), pair)
            for pair in candidates
        )
        chosen = screened[: settings.candidates] if settings.candidates > 0 else screened
        best: tuple[float, Pair, Demo] | None = None
        solver_seconds = 0.0
        tried: list[dict[str, Any]] = []
        stopped = None
        # The pre-planned trajectories are candidates at no solve: the best of them by the
        # screening, and the pre-planned belief demonstration of this step (the fallback).
        free: list[tuple[float, Pair, Demo, str]] = []
        for sigma, pair in screened:
            if pair in pool:
                free.append((sigma, pair, pool[pair], "pre-planned trajectory"))
                break
        planned = request.planned
        if settings.preplanned and planned is not None:
            planned_pair = self.pair_of(planned.start_q, planned.target)
            if planned_pair is not None and planned_pair not in used:
                ee = np.asarray(planned.ee, dtype=float)
                result = RempResult(
                    True,
                    PREPLANNED,
                    "the pre-planned belief demonstration",
                    0,
                    0.0,
                    math.nan,
                    np.asarray(planned.q, dtype=float),
                    ee,
                )
                fallback = Demo(
                    planned_pair, np.asarray(planned.start_q), np.asarray(planned.target), result
                )
                free.append((sigma_after(self.distances(ee)), planned_pair, fallback, "fallback"))
        for entry in free:
            if best is None or entry[0] < best[0]:
                best = entry[:3]
        for _, pair in chosen:
            if pair in pool:
                # warm-started from its pre-planned trajectory, as the greedy selection
                # warm-starts a pair from its previous step's
                mine._belief_previous[pair] = pool[pair].result
        for _, pair in chosen:
            now = clock()
            if deadline is not None and now > deadline:
                stopped = "budget"
                break
            if best is not None and search_until is not None and now > search_until:
                stopped = "search time"  # a plan that waited in the queue keeps its first
                break
            solved = mine.demo(pair, paths, "belief")
            if solved is None:
                tried.append({"pair": list(pair), "failed": mine.failures[-1]})
                continue
            solver_seconds += solved.result.seconds
            sigma = sigma_after(self.distances(solved.path))
            tried.append({"pair": list(pair), "sigma": sigma, "seconds": solved.result.seconds})
            if best is None or sigma < best[0] - SIGMA_GAIN:
                best = (sigma, pair, solved)
        record: dict[str, Any] = {
            "candidates": len(candidates),
            "solved": tried,
            "screened": len(chosen),
            "stopped": stopped,
            "compiled": list(mine.remp.compiled),
            "pre_planned": [
                {"pair": list(pair), "sigma": sigma, "source": source}
                for sigma, pair, _, source in free
            ],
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
            pair=list(pair),
            sigma=sigma,
            sigma_before=float(np.abs(before - truth).sum()),
            chose_pre_planned=any(demo is d for _, _, d, _ in free),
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
