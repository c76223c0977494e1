"""The adaptive condition's solver processes: one participant's next demonstration,
planned from their own answers (docs/protocol.md, section 9).

This module runs in the processes of the server's pool (:mod:`app.services.adaptive`)
and knows nothing of the database or the web: a job is a plain dict in, a plain dict
out. Each process builds every robot's planning problem once (ground truth, REMP's NLP,
the start and target sets, the static solution of every pair) and keeps it warm.

One job, for demonstration t of one robot:

1. the belief model is fitted to this participant's probes, each given the
   demonstrations seen before it (:func:`planner.humanfit.fit`, the fast path: gamma
   free, the config's weight and d0 and a small lapse rate fixed, one start, no
   intervals);
2. the pair is chosen as the greedy selection does: among the pairs not shown yet, the
   one whose REMP trajectory under the fitted belief leaves the lowest sigma (the
   calibration error of the fitted belief against the ground truth). With a positive
   ``candidates`` only that many pairs get a REMP solve: the ones whose static
   trajectory already leaves the lowest sigma (a screening that keeps the solve within
   the time budget), solved in that order. A candidate after the first solved one is
   started only before the job's ``search_until`` (the probe's time plus the search
   time): a plan that waited in the queue behind others keeps its first solved candidate
   rather than make the queue longer, and its record says where the search stopped;
3. the result is checked (target reached, joint limits, collisions) and animated as the
   bundle's demonstrations are.

A job that finds its deadline passed before it starts (it waited in the queue) returns
at once: its participant has had the fallback already.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import sys
import threading
import time
from typing import Any

import numpy as np

from planner import compiled, reachability
from planner.animation import animate
from planner.belief import prior, squared_distance_to_path
from planner.bundle import build_planner, rounded
from planner.config import Config, from_dict
from planner.constraints import constraint_violation
from planner.humanfit import BERNOULLI_TAU, FitError, fit, observe
from planner.remp import CONSTRAINT_TOLERANCE, TERMINAL_TOLERANCE
from planner.robot import load_robot
from planner.taskplan import Pair, Planner

# The answers' lapse rate held fixed in a single person's fit (a few dozen answers do
# not identify it alongside gamma).
LAPSE = 0.05
LIMIT_TOLERANCE = 1e-6
# gamma's search box in a single person's fit: beyond 1e4 the belief's kernel overflows
# near a path (exp(gamma d0)) and the solver sees NaNs.
GAMMA_BOUNDS = (1.0, 1e4)

_PLANNERS: dict[tuple[str, str], tuple[Planner, Config]] = {}
# Per planner: each pair's static path's normalised squared distance to every grid node
# (the screening's only geometry, the same for every participant).
_STATIC_D: dict[int, dict[Pair, np.ndarray]] = {}


# Per ground truth and path: the path's normalised squared distance to every grid node. The
# demonstrations a participant has seen come back in each of their plans (and the first,
# the bundle's, in everyone's); the oldest entries go first.
_PATH_D: dict[tuple[int, bytes], np.ndarray] = {}
PATH_CACHE = 256  # entries of 4,131 floats (A, B) at most: 8.5 MB


def _distances(planner: Planner, path: np.ndarray) -> np.ndarray:
    path = np.ascontiguousarray(path, dtype=float)
    key = (id(planner.gt), path.tobytes())  # a plan's planner is a copy sharing the grid
    found = _PATH_D.get(key)
    if found is None:
        scale = planner.robot.workspace_scale
        found = squared_distance_to_path(planner.gt.points, path) / scale**2
        found.flags.writeable = False
        if len(_PATH_D) >= PATH_CACHE:
            del _PATH_D[next(iter(_PATH_D))]
        _PATH_D[key] = found
    return found


def _updated(model: Any, belief: np.ndarray, d: np.ndarray) -> np.ndarray:
    """:func:`planner.belief.update` from the distances ``d`` (computed once)."""
    if model.KIND == "noisy_or":
        return np.asarray(belief + (1.0 - belief) * np.exp(-model.gamma * d))
    ratio = model.weight * np.exp(-model.gamma * (d - model.d0)) + (1.0 - model.weight)
    num = belief * ratio
    return np.asarray(num / (num + (1.0 - belief)))


_BARRIER: Any = None  # the pool's barrier: every process arrives once it is warm


def initialize(
    cache_dir: str | None,
    warm: list[tuple[str, dict[str, Any]]],
    barrier: Any = None,
    compile_nlp: bool = False,
) -> None:
    """The pool's initializer: one BLAS thread, the ground-truth cache, warm planners; with
    ``compile_nlp``, REMP's NLP functions compiled in the background where the cache has
    none yet (planner.compiled: the same solutions, faster), used as each is ready."""
    global _BARRIER
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(name, "1")
    if cache_dir:
        os.environ.setdefault("CALIB_CACHE_DIR", cache_dir)
    _BARRIER = barrier
    for robot, config in warm:
        # A robot that cannot be planned falls back (each job says why).
        with contextlib.suppress(Exception):
            planner_for(robot, config)
    if compile_nlp:
        threading.Thread(target=_compile_all, name="compile-nlp", daemon=True).start()


def _compile_all() -> None:
    """Compile each warm planner's NLP (one process of the pool compiles a given NLP, the
    others wait for it and load it) and use it; solves meanwhile run as before."""

    def say(message: str) -> None:  # the server's log: the pool's processes share stderr
        print(f"calib: live planner {os.getpid()}: {message}", file=sys.stderr, flush=True)

    if compiled.compiler() is None:
        say("no C compiler; the solves use CasADi's own evaluation (docs/deploy.md)")
        return
    for planner, _ in list(_PLANNERS.values()):
        name = planner.robot.name
        try:
            spent = planner.remp.compile(reachability.cache_dir())
        except Exception as exc:  # noqa: BLE001 - the solves go on uncompiled
            say(f"robot {name}: not compiled: {exc}")
            continue
        for kind, seconds in spent.items():
            if seconds > 0:
                say(f"robot {name}: {kind} NLP compiled in {seconds:.1f} s")


def ready(timeout: float) -> int:
    """Wait until every process of the pool is warm (one such job per process: a process
    waiting here takes no other job); returns this process's id."""
    if _BARRIER is not None:
        _BARRIER.wait(timeout)
    return os.getpid()


def planner_for(robot: str, config: dict[str, Any]) -> tuple[Planner, Config]:
    cfg = from_dict(config)
    key = (robot, cfg.hash())
    if key not in _PLANNERS:
        planner = build_planner(load_robot(robot), cfg)
        statics = {}
        for pair in planner.pairs:
            static = planner.static_for(pair)  # every pair's static solution: warm starts
            if static.success:
                statics[pair] = _distances(planner, static.ee)
        _STATIC_D[id(planner)] = statics
        _PLANNERS[key] = (planner, cfg)
    return _PLANNERS[key]


def warm(robot: str, config: dict[str, Any]) -> float:
    """Build the robot's planner in this process (seconds taken)."""
    t0 = time.perf_counter()
    planner_for(robot, config)
    return time.perf_counter() - t0


def _pair_of(planner: Planner, start_q: Any, target: Any) -> Pair | None:
    """The (start, target) pair of a demonstration already shown, if it is one of S x G."""
    scale = planner.robot.workspace_scale
    start_q, target = np.asarray(start_q, dtype=float), np.asarray(target, dtype=float)
    if start_q.shape != planner.starts.shape[1:] or target.shape != (2,):
        return None
    ds = np.linalg.norm(planner.starts - start_q, axis=1)
    dg = np.linalg.norm(planner.targets - target, axis=1) / scale
    s, g = int(np.argmin(ds)), int(np.argmin(dg))
    return (s, g) if ds[s] < 1e-3 and dg[g] < 1e-3 else None


def _fit(
    planner: Planner, paths: list[np.ndarray], job: dict[str, Any]
) -> tuple[Any, dict[str, Any]]:
    model = planner.model
    points = np.asarray(job["points"], dtype=float)
    scale = planner.robot.workspace_scale
    blocks = [
        observe(paths[: probe["seen"]], points, scale, np.asarray(probe["answers"], dtype=bool))
        for probe in job["probes"]
    ]
    # One person's answers read as the Bernoulli reader's (tau = 1), as before the response
    # model had a sharpness: a few dozen answers do not identify it beside gamma.
    fixed: dict[str, float] = {"lapse": LAPSE, "tau": BERNOULLI_TAU}
    if model.KIND == "mixture":
        fixed.update(weight=model.weight, d0=model.d0)
    summary: dict[str, Any] = {
        "kind": model.KIND,
        "prior": model.prior,
        "planner": {k: getattr(model, k) for k in ("gamma", "weight", "d0")},
        "fixed": fixed,
        "n_probes": len(blocks),
        "n_answers": int(sum(b.n_points for b in blocks)),
    }
    try:
        result = fit(
            blocks,
            kind=model.KIND,
            prior=model.prior,
            fixed=fixed,
            start={"gamma": model.gamma},
            n_starts=1,
            intervals=False,
            bounds={"gamma": GAMMA_BOUNDS},
        )
    except FitError as exc:
        summary.update(fitted=False, note=str(exc))
        return model, summary
    fitted = result.model()
    summary.update(
        fitted=True,
        parameters={k: getattr(fitted, k) for k in ("gamma", "weight", "d0")},
        log_likelihood=result.log_likelihood,
        converged=result.converged,
        seconds=result.seconds,
    )
    return fitted, summary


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


def plan(job: dict[str, Any]) -> dict[str, Any]:
    """Demonstration t for one participant and robot (see the module's docstring)."""
    t0 = time.perf_counter()
    deadline = float(job["deadline"])
    if time.time() > deadline:
        return {"ok": False, "reason": "queued past the time budget", "seconds": 0.0}
    planner, cfg = planner_for(job["robot"], job["config"])
    paths = [np.asarray(p, dtype=float) for p in job["paths"]]
    model, belief = _fit(planner, paths, job)
    mine = dataclasses.replace(planner, model=model, failures=[])
    mine.begin()
    used = {_pair_of(planner, s, g) for s, g in job["shown"]}
    statics = _STATIC_D[id(planner)]
    candidates = [pair for pair in mine.pairs if pair not in used and pair in statics]
    # The fitted belief on the grid after the demonstrations shown, then each candidate's
    # sigma after its static path (the screening) from the distances computed once.
    truth = mine.gt.flat.astype(float)
    before = prior(model, len(truth))
    for path in paths:
        before = _updated(model, before, _distances(mine, path))
    screened = [
        (float(np.abs(_updated(model, before, statics[pair]) - truth).sum()), pair)
        for pair in candidates
    ]
    screened.sort()
    limit = int(job.get("candidates") or 0)
    chosen = screened[:limit] if limit > 0 else screened
    best: tuple[float, Pair, Any] | None = None
    solver_seconds = 0.0
    tried: list[dict[str, Any]] = []
    search_until = float(job.get("search_until", deadline))
    stopped = None
    for _, pair in chosen:
        now = time.time()
        if now > deadline:
            stopped = "budget"
            break
        if best is not None and now > search_until:
            stopped = "search time"  # a plan that waited in the queue keeps its first
            break
        demo = mine.demo(pair, paths, "belief")
        if demo is None:
            tried.append({"pair": list(pair), "failed": mine.failures[-1]})
            continue
        solver_seconds += demo.result.seconds
        after = _updated(model, before, _distances(mine, demo.path))
        sigma = float(np.abs(after - truth).sum())
        tried.append({"pair": list(pair), "sigma": sigma, "seconds": demo.result.seconds})
        if best is None or sigma < best[0]:
            best = (sigma, pair, demo)
    base: dict[str, Any] = {
        "belief": belief,
        "solver_seconds": solver_seconds,
        "plan": {
            "candidates": len(candidates),
            "solved": tried,
            "screened": len(chosen),
            "stopped": stopped,
            "compiled": list(mine.remp.compiled),
        },
    }
    if best is None:
        reason = "no candidate pair could be planned"
        if tried == [] and chosen:
            reason = "the time budget ran out before a solve"
        return {**base, "ok": False, "reason": reason, "seconds": time.perf_counter() - t0}
    sigma, pair, demo = best
    result = demo.result
    checks = check(mine, result.q, result.ee, demo.target)
    base["plan"].update(
        pair=list(pair), sigma=sigma, sigma_before=float(np.abs(before - truth).sum())
    )
    base["solver"] = result.solver_stats()
    base["checks"] = checks
    if not checks["passed"]:
        failed = [k for k in ("target_reached", "joint_limits", "collision_free") if not checks[k]]
        return {
            **base,
            "ok": False,
            "reason": f"failed its checks: {', '.join(failed)}",
            "seconds": time.perf_counter() - t0,
        }
    anim = animate(mine.robot, result.q, cfg.animation)
    record = rounded(
        {
            "start_q": demo.start_q,
            "target": demo.target,
            "q": result.q,
            "ee": result.ee,
            "frames": anim.frames,
            "fps": anim.fps,
            "duration_s": anim.duration_s,
            "solver": result.solver_stats(),
            "simulated_iou_after": None,
        }
    )
    return {**base, "ok": True, "demo": record, "seconds": time.perf_counter() - t0}
