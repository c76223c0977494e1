"""The paper's simulation study: IoU and collaboration reward against the number of demos.

For each robot and method the planner produces ``max_demos`` demonstrations
(belief and static: the greedy REMP-T task planning, whose selection is
incremental, so its first ``t`` demos are the ``t``-demo plan; traversal: one
draw per seed). After each demonstration ``t`` the simulated human's belief
(:mod:`planner.belief`) gives

- ``iou``: IoU of ``{b > 0.5}`` against the ground truth over the workspace grid
  (the paper's figure);
- ``iou_queries``: the same over the query points (what participants are scored on);
- ``reward``: the *exact* expected team reward of the Boltzmann human
  (:mod:`planner.human`) holding that belief, against the robot's uniform policy
  and the true reachability of the objects (no game sampling).

Traversal is random: its figures are the mean over ``n_seeds`` seeds (seeds
``0 .. n_seeds - 1`` of the traversal generator), with the standard error
(sample SD / sqrt(n)) beside each. Seeds are spread over a process pool; each
seed's result depends on the seed alone, so the output does not depend on the
number of workers.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from planner import PlannerError, __version__
from planner import belief as belief_model
from planner.bundle import build_planner
from planner.config import Config
from planner.game import GameObject, objects_from_dicts
from planner.human import expected_reward
from planner.metrics import iou
from planner.reachability import classify_points, ground_truth, query_points
from planner.robot import Robot, load_robot
from planner.taskplan import Planner, select
from planner.traversal import traversal_demos

__all__ = [
    "METHODS",
    "Scene",
    "SimTask",
    "add_parser",
    "build_scene",
    "measures_after_each",
    "mean_and_se",
    "planned_paths",
    "run_sim_task",
    "run_tasks",
    "simulate",
]

METHODS = ("belief", "static", "traversal")


@dataclass(frozen=True)
class Scene:
    """What the measures need about one robot.

    ``grid_points`` (M, 2) with ``grid_truth`` bool (M,); ``query_points`` (Q, 2)
    with ``query_truth`` bool (Q,); the game's ``objects`` (their ``reachable``
    flags are the ground truth); ``scale`` the workspace width (m) for the belief.
    """

    name: str
    grid_points: np.ndarray
    grid_truth: np.ndarray
    query_points: np.ndarray
    query_truth: np.ndarray
    objects: tuple[GameObject, ...]
    scale: float

    def __post_init__(self) -> None:
        m = len(self.grid_points)
        if self.grid_points.shape != (m, 2) or self.grid_truth.shape != (m,):
            raise ValueError(
                f"grid: expected points (M, 2) and truth (M,), got "
                f"{self.grid_points.shape} and {self.grid_truth.shape}"
            )
        q = len(self.query_points)
        if self.query_points.shape != (q, 2) or self.query_truth.shape != (q,):
            raise ValueError(
                f"queries: expected points (Q, 2) and truth (Q,), got "
                f"{self.query_points.shape} and {self.query_truth.shape}"
            )

    @property
    def object_points(self) -> np.ndarray:
        """Object positions, shape (n_objects, 2)."""
        return np.array([[o.x, o.y] for o in self.objects], dtype=float).reshape(-1, 2)


def measures_after_each(
    scene: Scene,
    model: belief_model.BeliefModel,
    paths: Sequence[np.ndarray],
    temperature: float,
) -> dict[str, list[float]]:
    """``iou``, ``iou_queries`` and ``reward`` after each of ``paths`` (end-effector (K, 2)).

    Each list has ``len(paths)`` entries: entry ``t - 1`` is after the first ``t`` demos.
    """
    grid_n, query_n = len(scene.grid_points), len(scene.query_points)
    points = np.concatenate([scene.grid_points, scene.query_points, scene.object_points])
    b = belief_model.prior(model, len(points))
    out: dict[str, list[float]] = {"iou": [], "iou_queries": [], "reward": []}
    for path in paths:
        b = belief_model.update(model, b, points, np.asarray(path, dtype=float), scene.scale)
        est = belief_model.estimate(b)
        out["iou"].append(iou(est[:grid_n], scene.grid_truth))
        out["iou_queries"].append(iou(est[grid_n : grid_n + query_n], scene.query_truth))
        out["reward"].append(
            expected_reward(scene.objects, b[grid_n + query_n :].tolist(), temperature)
        )
    return out


def mean_and_se(samples: Sequence[Sequence[float]]) -> tuple[list[float], list[float]]:
    """Column means and standard errors (sample SD, n - 1, over sqrt(n)) of (n_seeds, T)."""
    a = np.asarray(samples, dtype=float)
    if a.ndim != 2 or len(a) == 0:
        raise ValueError(f"samples: expected shape (n_seeds, T), got {a.shape}")
    mean = a.mean(axis=0)
    se = a.std(axis=0, ddof=1) / np.sqrt(len(a)) if len(a) > 1 else np.zeros(a.shape[1])
    return [float(v) for v in mean], [float(v) for v in se]


# -- planning per robot and method ------------------------------------------------------
TRAVERSAL_CHUNK = 10  # seeds per pool task


def build_scene(robot: Robot, config: Config) -> Scene:
    """Ground truth on the grid and at the query points, and the game's objects."""
    gt = ground_truth(robot, config.ground_truth.resolution[robot.name])
    qp = query_points(robot)
    raw = robot.objects
    opts = np.array([[o["x"], o["y"]] for o in raw], dtype=float).reshape(-1, 2)
    o_reach = classify_points(robot, opts) if len(raw) else np.zeros(0, bool)
    objects = objects_from_dicts(
        {**o, "reachable": bool(r)} for o, r in zip(raw, o_reach, strict=True)
    )
    return Scene(
        name=robot.name,
        grid_points=gt.points,
        grid_truth=gt.reachable.ravel().astype(bool),
        query_points=qp,
        query_truth=np.asarray(classify_points(robot, qp), dtype=bool),
        objects=objects,
        scale=robot.workspace_scale,
    )


@dataclass(frozen=True)
class SimTask:
    """One unit of work: a robot's belief or static plan, or a chunk of traversal seeds."""

    robot: str
    method: str
    seeds: tuple[int, ...] = ()


# per process: planners and scenes keyed by robot and config hash
_CONTEXT: dict[str, tuple[Planner, Scene]] = {}


def _context(name: str, config: Config) -> tuple[Planner, Scene]:
    key = f"{name}:{config.hash()}"
    if key not in _CONTEXT:
        robot = load_robot(name)
        _CONTEXT[key] = (build_planner(robot, config), build_scene(robot, config))
    planner, scene = _CONTEXT[key]
    planner.failures.clear()
    return planner, scene


def planned_paths(planner: Planner, method: str, max_demos: int, config: Config) -> list[list]:
    """End-effector paths after each t = 1..max_demos, as ``paths[t - 1]`` = the t-demo plan.

    The greedy selector is incremental (the t-demo plan is the first t demos of the
    ``max_demos`` plan), so it plans once; the other selectors plan each t anew.
    """
    params = config.taskplan
    if params.selector == "greedy":
        demos = select(planner, max_demos, method, params)
        paths = [d.path for d in demos]
        return [paths[:t] for t in range(1, max_demos + 1)]
    return [[d.path for d in select(planner, t, method, params)] for t in range(1, max_demos + 1)]


def _measures_of_plans(
    scene: Scene, model: belief_model.BeliefModel, plans: list[list], temperature: float
) -> dict[str, list[float]]:
    # plans[t - 1] holds t paths; when each is a prefix of the next, one pass suffices
    last = plans[-1]
    nested = all(
        len(p) == t + 1 and all(a is b for a, b in zip(p, last, strict=False))
        for t, p in enumerate(plans)
    )
    if nested:
        return measures_after_each(scene, model, last, temperature)
    out: dict[str, list[float]] = {"iou": [], "iou_queries": [], "reward": []}
    for paths in plans:
        m = measures_after_each(scene, model, paths, temperature)
        for key in out:
            out[key].append(m[key][-1])
    return out


def run_sim_task(
    task: SimTask, config: Config, max_demos: int, human: belief_model.BeliefModel | None
) -> dict[str, Any]:
    """Plan one task with ``config`` and measure it with the human model ``human``.

    ``human`` is the simulated participant's belief model (default: the planner's own,
    ``config.belief``). Returns ``{"task", "series": [per seed or one {iou, ...}],
    "seconds", "failures"}``.
    """
    t0 = time.perf_counter()
    planner, scene = _context(task.robot, config)
    model = config.belief if human is None else human
    temperature = config.human.temperature
    series = []
    if task.method in ("belief", "static"):
        plans = planned_paths(planner, task.method, max_demos, config)
        series.append(_measures_of_plans(scene, model, plans, temperature))
    elif task.method == "traversal":
        margin = config.taskplan.target_margin
        for seed in task.seeds:
            demos = traversal_demos(planner, max_demos, seed, config.traversal, margin)
            series.append(measures_after_each(scene, model, [d.path for d in demos], temperature))
    else:
        raise PlannerError(f"unknown method {task.method!r}; expected belief|static|traversal")
    return {
        "task": task,
        "series": series,
        "seconds": time.perf_counter() - t0,
        "failures": list(planner.failures),
    }


def _run_star(args: tuple) -> dict[str, Any]:
    return run_sim_task(*args)


def make_sim_tasks(robots: Sequence[str], methods: Sequence[str], n_seeds: int) -> list[SimTask]:
    tasks = []
    for robot in robots:
        for method in methods:
            if method == "traversal":
                for i in range(0, n_seeds, TRAVERSAL_CHUNK):
                    seeds = tuple(range(i, min(i + TRAVERSAL_CHUNK, n_seeds)))
                    tasks.append(SimTask(robot, method, seeds))
            else:
                tasks.append(SimTask(robot, method))
    return tasks


def run_tasks(
    jobs: Sequence[tuple],
    workers: int,
    func: Callable[[tuple], dict[str, Any]],
    on_done: Callable[[dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """``func(job)`` for every job, on ``workers`` processes; results in the jobs' order."""
    results: list[dict[str, Any] | None] = [None] * len(jobs)
    if workers > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = {pool.submit(func, job): i for i, job in enumerate(jobs)}
            for fut in as_completed(futures):
                out = fut.result()
                results[futures[fut]] = out
                if on_done:
                    on_done(out)
    else:
        for i, job in enumerate(jobs):
            out = func(job)
            results[i] = out
            if on_done:
                on_done(out)
    return [r for r in results if r is not None]


def simulate(
    config: Config,
    robots: Sequence[str] | None = None,
    methods: Sequence[str] = METHODS,
    max_demos: int = 10,
    n_seeds: int | None = None,
    workers: int | None = None,
    human_gamma: float | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """The simulation results in STUDY.md section 2's shape, plus a ``"meta"`` entry.

    ``human_gamma`` changes the simulated participant's gamma only; the planner
    keeps ``config.belief`` (the sensitivity runs at gamma / 2 and 2 gamma).
    """
    robots = list(config.robots if robots is None else robots)
    methods = list(methods)
    bad = set(methods) - set(METHODS)
    if bad:
        raise PlannerError(f"unknown method(s) {sorted(bad)}; expected {list(METHODS)}")
    if max_demos < 1:
        raise PlannerError(f"max_demos: expected >= 1, got {max_demos}")
    workers = config.workers if workers is None else workers
    t0 = time.perf_counter()
    configs = {name: config.for_robot(name) for name in robots}
    seeds = {
        name: configs[name].traversal.n_seeds if n_seeds is None else n_seeds for name in robots
    }
    tasks = [t for name in robots for t in make_sim_tasks([name], methods, seeds[name])]
    # ground truth first, in this process (cached on disk for the workers)
    for name in robots:
        ground_truth(load_robot(name), configs[name].ground_truth.resolution[name], workers)
    jobs = []
    for task in tasks:
        cfg = configs[task.robot]
        human = None if human_gamma is None else replace(cfg.belief, gamma=float(human_gamma))
        jobs.append((task, cfg, max_demos, human))
    done = [0]

    def on_done(out: dict[str, Any]) -> None:
        done[0] += 1
        if progress:
            task = out["task"]
            what = f"{task.robot} {task.method}"
            if task.seeds:
                what += f" seeds {task.seeds[0]}-{task.seeds[-1]}"
            failed = f", {len(out['failures'])} failed solve(s) skipped" if out["failures"] else ""
            progress(f"[{done[0]}/{len(jobs)}] {what} ({out['seconds']:.1f} s{failed})")

    results = run_tasks(jobs, workers, _run_star, on_done)

    out: dict[str, Any] = {"robots": {}}
    for name in robots:
        entry: dict[str, Any] = {}
        for method in methods:
            mine = [r for r in results if r["task"].robot == name and r["task"].method == method]
            series = [s for r in mine for s in r["series"]]
            if method != "traversal":
                entry[method] = {k: series[0][k] for k in ("iou", "iou_queries", "reward")}
                continue
            rec: dict[str, Any] = {}
            for key in ("iou", "iou_queries", "reward"):
                mean, se = mean_and_se([s[key] for s in series])
                rec[key], rec[f"{key}_se"] = mean, se
            rec["n_seeds"] = len(series)
            entry[method] = rec
        out["robots"][name] = entry
    out["meta"] = {
        "planner_version": __version__,
        "config_version": config.version,
        "config_hash": config.hash(),
        "max_demos": max_demos,
        "temperature": {n: configs[n].human.temperature for n in robots},
        "planner_gamma": {n: configs[n].belief.gamma for n in robots},
        "human_gamma": {
            n: configs[n].belief.gamma if human_gamma is None else float(human_gamma)
            for n in robots
        },
        "reward": "exact expectation over the Boltzmann human's and the robot's choices",
        "seconds": round(time.perf_counter() - t0, 1),
    }
    return out


# -- command line --------------------------------------------------------------------------
def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """The ``simulate`` subcommand (registered by :mod:`planner.cli`)."""
    p = subparsers.add_parser(
        "simulate",
        help="simulate calibration and the game; IoU and reward after 1..max-demos demos",
        description="For each robot and method, the simulated IoU (grid and query points) "
        "and the expected collaboration reward after 1..max-demos demonstrations "
        "(traversal: mean and standard error over its seeds).",
    )
    p.add_argument("--robots", default=None, help="comma-separated, e.g. A,B,C (default: config)")
    p.add_argument(
        "--methods",
        default=",".join(METHODS),
        help="comma-separated subset of belief,static,traversal",
    )
    p.add_argument("--max-demos", type=int, default=10, help="demonstrations (default 10)")
    p.add_argument("--json", type=Path, default=None, help="results JSON file to write")
    p.add_argument(
        "--plot",
        type=Path,
        default=None,
        metavar="DIR",
        help="write the figures (PNG and SVG) into DIR",
    )
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        help="config JSON (default: the planner's default config)",
    )
    p.add_argument(
        "--seeds",
        type=int,
        default=None,
        help="traversal seeds (default: the config's traversal.n_seeds, 100)",
    )
    p.add_argument(
        "--workers", type=int, default=None, help="processes (default: the config's 'workers')"
    )
    p.add_argument(
        "--human-gamma",
        type=float,
        default=None,
        help="the simulated human's gamma (the planner keeps the config's)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=run_simulate)


def _split(text: str | None) -> list[str] | None:
    if text is None:
        return None
    return [s.strip() for s in text.split(",") if s.strip()]


def run_simulate(args: argparse.Namespace) -> int:
    from planner.config import load_config

    config = load_config(args.config)
    log = None if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    results = simulate(
        config,
        robots=_split(args.robots),
        methods=_split(args.methods) or list(METHODS),
        max_demos=args.max_demos,
        n_seeds=args.seeds,
        workers=args.workers,
        human_gamma=args.human_gamma,
        progress=log,
    )
    text = json.dumps(results, indent=1) + "\n"
    if args.json is not None:
        write_atomic(args.json, text)
        if log:
            log(f"wrote {args.json} ({results['meta']['seconds']} s)")
    else:
        sys.stdout.write(text)
    if args.plot is not None:
        from planner.plots import plot_simulation

        for path in plot_simulation(results, args.plot):
            if log:
                log(f"wrote {path}")
    return 0


def write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    tmp.write_text(text)
    tmp.replace(path)
