"""The adaptive condition's solver processes: one participant's next demonstration,
planned from their own answers (docs/protocol.md, section 9).

This module runs in the processes of the server's pool (:mod:`app.services.adaptive.adaptive`)
and knows nothing of the database or the web: a job is a plain dict in, a plain dict
out. Each process builds every robot's live planner once (:class:`planner.live.LivePlanner`:
ground truth, REMP's NLP, the start and target sets, the static solution of every pair
and the pre-planned candidates) and keeps it warm.

A job, for demonstration t of one robot, is planned by :meth:`planner.live.LivePlanner.plan`
(the fit, the screened candidates and the checks: the same function that
``python -m planner simulate adaptive`` runs), with the job's settings and its wall-clock
limits: the deadline (the probe's time plus the budget) and ``search_until`` (the probe's
time plus the search time; once the plan has a candidate, a solve is started only before
it). A plan that passes its checks is animated as the bundle's demonstrations are.

A job that finds its deadline passed before it starts (it waited in the queue) returns
at once: its participant has had the fallback already.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from planner import compiled, reachability
from planner.animation import animate
from planner.bundle import build_planner, rounded
from planner.config import Config, from_dict
from planner.live import LivePlanner, LiveRequest, LiveSettings, PrePlanned, ProbeAnswers
from planner.robot import load_robot

# A solver process's own state, set by the pool's initializer (:func:`initialize`): a
# module's globals are the process's, and each process of a pool (one per app: the
# app's runtime holds the pool, app.services.adaptive.adaptive.Planning) has its own. The server's
# process holds none of it; a test or a benchmark that plans in its own process builds
# its planners here as a solver process does.
_PLANNERS: dict[tuple[str, str], tuple[LivePlanner, Config]] = {}
# The planner's cache (ground truth, compiled NLP functions): the server's, given to the
# initializer; without one (planning in a process of its own), the planner's default.
_CACHE_DIR: Path | None = None
_BARRIER: Any = None  # the pool's barrier: every process arrives once it is warm


def initialize(
    cache_dir: str | None,
    warm: list[tuple[str, dict[str, Any]]],
    barrier: Any = None,
    compile_nlp: bool = False,
    server_pid: int | None = None,
) -> None:
    """The pool's initializer: one BLAS thread, the ground-truth cache, warm planners; with
    ``compile_nlp``, REMP's NLP functions compiled in the background where the cache has
    none yet (planner.compiled: the same solutions, faster), used as each is ready. With
    ``server_pid``, the process ends itself once that server process is gone (killed
    without the chance to stop its pool)."""
    global _BARRIER, _CACHE_DIR
    if server_pid is not None:
        threading.Thread(
            target=_end_with, args=(server_pid,), name="end-with-server", daemon=True
        ).start()
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(name, "1")
    _CACHE_DIR = Path(cache_dir) if cache_dir else None
    _BARRIER = barrier
    for robot, config in warm:
        # A robot that cannot be planned falls back (each job says why).
        with contextlib.suppress(Exception):
            planner_for(robot, config)
    if compile_nlp:
        threading.Thread(target=_compile_all, name="compile-nlp", daemon=True).start()


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, dead and not yet reaped, does not)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    except OSError:  # no /proc: the signal check alone
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _end_with(server_pid: int, every_s: float = 0.5) -> None:
    while _alive(server_pid):
        time.sleep(every_s)
    os._exit(0)


def _compile_all() -> None:
    """Compile each warm planner's NLP (one process of the pool compiles a given NLP, the
    others wait for it and load it) and use it; solves meanwhile run as before."""

    def say(message: str) -> None:  # the server's log: the pool's processes share stderr
        print(f"calib: live planner {os.getpid()}: {message}", file=sys.stderr, flush=True)

    if compiled.compiler() is None:
        say("no C compiler; the solves use CasADi's own evaluation (docs/deploy.md)")
        return
    for live, _ in list(_PLANNERS.values()):
        planner = live.planner
        name = planner.robot.name
        try:
            spent = planner.remp.compile(cache_directory())
        except Exception as exc:  # noqa: BLE001 - the solves go on uncompiled
            say(f"robot {name}: not compiled: {exc}")
            continue
        for kind, seconds in spent.items():
            if seconds > 0:
                say(f"robot {name}: {kind} NLP compiled in {seconds:.1f} s")


def cache_directory() -> Path:
    """The planner's cache in this process: the server's, else the planner's default."""
    return reachability.cache_dir() if _CACHE_DIR is None else _CACHE_DIR


def ready(timeout: float) -> int:
    """Wait until every process of the pool is warm (one such job per process: a process
    waiting here takes no other job); returns this process's id."""
    if _BARRIER is not None:
        _BARRIER.wait(timeout)
    return os.getpid()


def planner_for(robot: str, config: dict[str, Any]) -> tuple[LivePlanner, Config]:
    cfg = from_dict(config)
    key = (robot, cfg.hash())
    if key not in _PLANNERS:
        planner = build_planner(load_robot(robot), cfg, cache_directory())
        _PLANNERS[key] = (LivePlanner(planner, steps=cfg.demos_per_robot), cfg)
    return _PLANNERS[key]


def warm(robot: str, config: dict[str, Any]) -> float:
    """Build the robot's planner in this process (seconds taken)."""
    t0 = time.perf_counter()
    planner_for(robot, config)
    return time.perf_counter() - t0


def request_of(job: dict[str, Any]) -> LiveRequest:
    """The live planner's request from a job's plain data."""
    planned = job.get("planned")
    return LiveRequest(
        paths=[np.asarray(p, dtype=float) for p in job["paths"]],
        shown=[(np.asarray(s, dtype=float), np.asarray(g, dtype=float)) for s, g in job["shown"]],
        points=np.asarray(job["points"], dtype=float),
        probes=[
            ProbeAnswers(int(p["seen"]), np.asarray(p["answers"], dtype=bool))
            for p in job["probes"]
        ],
        planned=None
        if planned is None
        else PrePlanned(
            ee=np.asarray(planned["ee"], dtype=float),
            q=np.asarray(planned["q"], dtype=float),
            start_q=np.asarray(planned["start_q"], dtype=float),
            target=np.asarray(planned["target"], dtype=float),
        ),
    )


def plan(job: dict[str, Any]) -> dict[str, Any]:
    """Demonstration t for one participant and robot (see the module's docstring)."""
    t0 = time.perf_counter()
    deadline = float(job["deadline"])
    if time.time() > deadline:
        return {"ok": False, "reason": "queued past the time budget", "seconds": 0.0}
    live, cfg = planner_for(job["robot"], job["config"])
    result = live.plan(
        request_of(job),
        LiveSettings.from_dict(job.get("settings") or {}),
        deadline=deadline,
        search_until=float(job.get("search_until", deadline)),
    )
    out = result.record()
    if result.ok:
        assert result.demo is not None
        demo = result.demo
        anim = animate(live.planner.robot, demo.result.q, cfg.animation)
        out["demo"] = rounded(
            {
                "start_q": demo.start_q,
                "target": demo.target,
                "q": demo.result.q,
                "ee": demo.result.ee,
                "frames": anim.frames,
                "fps": anim.fps,
                "duration_s": anim.duration_s,
                "solver": demo.result.solver_stats(),
                "simulated_iou_after": None,
            }
        )
    out["seconds"] = time.perf_counter() - t0
    return out
