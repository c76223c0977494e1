"""The paper's simulation study: IoU and collaboration reward against the number of demos.

For each robot and method the planner produces ``max_demos`` demonstrations
(belief: the greedy REMP-T task planning, whose selection is incremental, so its
first ``t`` demos are the ``t``-demo plan; static: belief's (start, target) pairs
in belief's order with the static cost; ``static_own``, a sensitivity variant:
static's own greedy selection; traversal: one draw per seed). After each
demonstration ``t`` the simulated human's belief (:mod:`planner.belief`) gives

- ``iou``: IoU of ``{b > 0.5}`` against the ground truth over the workspace grid
  (the paper's figure);
- ``iou_queries``: the same over the query points (what participants are scored on);
- ``reward``: the *exact* expected team reward of the Boltzmann human
  (:mod:`planner.human`) holding that belief, against the robot's uniform policy
  and the true reachability of the objects (no game sampling);
- with ``layouts`` > 0, ``reward_layouts``: that reward averaged over seeded object
  layouts (:mod:`planner.layouts`; 2 reachable and 2 unreachable objects away
  from the boundary), with ``reward_layouts_se`` its standard error over layouts.

Traversal is random: its figures are the mean over ``n_seeds`` seeds (seeds
``0 .. n_seeds - 1`` of the traversal generator), with the standard error
(sample SD / sqrt(n)) beside each. Seeds are spread over a process pool; each
seed's result depends on the seed alone, so the output does not depend on the
number of workers.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import as_completed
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
from planner.layouts import sample_layouts
from planner.metrics import iou
from planner.parallel import add_ray_argument, executor, uses_pool
from planner.reachability import classify_points, ground_truth, query_points
from planner.robot import Robot, load_robot
from planner.taskplan import Planner, on_pairs, select
from planner.traversal import traversal_demos

__all__ = [
    "ALL_METHODS",
    "METHODS",
    "Layouts",
    "LayoutSpec",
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
EXTRA_METHODS = ("static_own",)  # sensitivity variant: static's own greedy selection
ALL_METHODS = METHODS + EXTRA_METHODS


@dataclass(frozen=True)
class Scene:
    """What the measures need about one robot.

    ``grid_points`` (M, 2) with ``grid_truth`` bool (M,); ``query_points`` (Q, 2)
    with ``query_truth`` bool (Q,); the game's ``objects`` (their ``reachable``
    flags are the ground truth); ``scale`` the workspace width (m) for the belief;
    ``layouts``: extra object layouts whose reward is reported as ``reward_layouts``.
    """

    name: str
    grid_points: np.ndarray
    grid_truth: np.ndarray
    query_points: np.ndarray
    query_truth: np.ndarray
    objects: tuple[GameObject, ...]
    scale: float
    layouts: tuple[tuple[GameObject, ...], ...] = ()

    def __post_init__(self) -> None:
        m = len(self.grid_points)
        d = self.grid_points.shape[1] if self.grid_points.ndim == 2 else 0
        if d not in (2, 3) or self.grid_truth.shape != (m,):
            raise ValueError(
                f"grid: expected points (M, 2) or (M, 3) and truth (M,), got "
                f"{self.grid_points.shape} and {self.grid_truth.shape}"
            )
        q = len(self.query_points)
        if self.query_points.shape != (q, d) or self.query_truth.shape != (q,):
            raise ValueError(
                f"queries: expected points (Q, {d}) and truth (Q,), got "
                f"{self.query_points.shape} and {self.query_truth.shape}"
            )

    @property
    def dims(self) -> int:
        return int(self.grid_points.shape[1])

    @property
    def object_points(self) -> np.ndarray:
        """Object positions, shape (n_objects, dims)."""
        pts = [o.position for o in self.objects]
        return np.array(pts, dtype=float).reshape(-1, self.dims)

    @property
    def layout_points(self) -> np.ndarray:
        """Every layout's object positions, concatenated, shape (sum of sizes, dims)."""
        pts = [o.position for layout in self.layouts for o in layout]
        return np.array(pts, dtype=float).reshape(-1, self.dims)


def measures_after_each(
    scene: Scene,
    model: belief_model.BeliefModel,
    paths: Sequence[np.ndarray],
    temperature: float,
    last_only: bool = False,
    rewards: bool = True,
) -> dict[str, list[float]]:
    """``iou``, ``iou_queries`` and ``reward`` after each of ``paths`` (end-effector (K, 2)).

    Each list has ``len(paths)`` entries: entry ``t - 1`` is after the first ``t`` demos.
    With layouts, ``reward_by_layout[t - 1]`` lists the reward of each layout.
    ``last_only``: one entry, after all of ``paths``. ``rewards=False``: the IoUs alone
    (``reward`` stays empty; the exact reward is most of the cost).
    """
    grid_n, query_n = len(scene.grid_points), len(scene.query_points)
    obj_n = len(scene.objects)
    points = np.concatenate(
        [scene.grid_points, scene.query_points, scene.object_points, scene.layout_points]
    )
    b = belief_model.prior(model, len(points))
    out: dict[str, list] = {"iou": [], "iou_queries": [], "reward": []}
    if scene.layouts:
        out["reward_by_layout"] = []
    for i, path in enumerate(paths):
        b = belief_model.update(model, b, points, np.asarray(path, dtype=float), scene.scale)
        if last_only and i < len(paths) - 1:
            continue
        est = belief_model.estimate(b)
        out["iou"].append(iou(est[:grid_n], scene.grid_truth))
        out["iou_queries"].append(iou(est[grid_n : grid_n + query_n], scene.query_truth))
        start = grid_n + query_n
        if not rewards:
            continue
        out["reward"].append(
            expected_reward(scene.objects, b[start : start + obj_n].tolist(), temperature)
        )
        if scene.layouts:
            k = start + obj_n
            row = []
            for layout in scene.layouts:
                row.append(expected_reward(layout, b[k : k + len(layout)].tolist(), temperature))
                k += len(layout)
            out["reward_by_layout"].append(row)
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


@dataclass(frozen=True)
class LayoutSpec:
    """Seeded object layouts (:func:`planner.layouts.sample_layouts`); ``n`` = 0: none."""

    n: int = 0
    seed: int = 0
    min_distance: float = 0.05  # m from the reachability boundary


Layouts = tuple[tuple[GameObject, ...], ...]


# Drawing the layouts says how far it got at least this often (the PR2's take minutes).
LAYOUT_PROGRESS_S = 10.0


def resolve_layouts(
    robot: Robot,
    config: Config,
    spec: LayoutSpec | None,
    progress: Callable[[str], None] | None = None,
) -> Layouts:
    """The layouts of ``spec`` for ``robot`` (empty when ``spec`` is None or n = 0);
    ``progress`` hears how many are drawn, at least every :data:`LAYOUT_PROGRESS_S`."""
    if spec is None or spec.n <= 0:
        return ()
    if robot.is_3d:
        raise PlannerError(
            f"robot {robot.name}: object layouts are drawn on a plane; a 3D robot's game "
            "uses the objects of its file (run it without --layouts)"
        )
    gt = ground_truth(robot, config.ground_truth.for_robot(robot))
    if progress is None:
        return tuple(sample_layouts(robot, gt, spec.n, spec.seed, spec.min_distance))
    t0 = time.perf_counter()
    last = [t0]
    progress(f"{robot.name}: drawing {spec.n} object layouts {spec.min_distance} m from the edge")

    def drawn(k: int) -> None:
        now = time.perf_counter()
        if now - last[0] >= LAYOUT_PROGRESS_S or k == spec.n:
            last[0] = now
            progress(f"{robot.name}: {k}/{spec.n} layouts drawn ({now - t0:.1f} s)")

    return tuple(sample_layouts(robot, gt, spec.n, spec.seed, spec.min_distance, progress=drawn))


def build_scene(robot: Robot, config: Config, layouts: LayoutSpec | Layouts | None = None) -> Scene:
    """Ground truth on the grid and at the query points, the game's objects and layouts.

    ``layouts``: a :class:`LayoutSpec` to draw, or layouts already drawn.
    """
    gt = ground_truth(robot, config.ground_truth.for_robot(robot))
    qp = query_points(robot)
    raw = robot.objects
    opts = np.array([[o[k] for k in robot.axes] for o in raw], dtype=float).reshape(-1, robot.dims)
    o_reach = classify_points(robot, opts) if len(raw) else np.zeros(0, bool)
    objects = objects_from_dicts(
        {**o, "reachable": bool(r)} for o, r in zip(raw, o_reach, strict=True)
    )
    if isinstance(layouts, LayoutSpec) or layouts is None:
        extra = resolve_layouts(robot, config, layouts)
    else:
        extra = tuple(tuple(layout) for layout in layouts)
    return Scene(
        name=robot.name,
        grid_points=gt.points,
        grid_truth=gt.reachable.ravel().astype(bool),
        query_points=qp,
        query_truth=np.asarray(classify_points(robot, qp), dtype=bool),
        objects=objects,
        scale=robot.workspace_scale,
        layouts=extra,
    )


@dataclass(frozen=True)
class SimTask:
    """One unit of work: a robot's planned method(s), or a chunk of traversal seeds.

    A belief or static task plans belief's selection and measures every method of
    ``with_methods`` (default: ``method`` alone) on it: static demonstrates
    belief's pairs, so the two are planned together.
    """

    robot: str
    method: str
    seeds: tuple[int, ...] = ()
    with_methods: tuple[str, ...] = ()

    @property
    def methods(self) -> tuple[str, ...]:
        return self.with_methods or (self.method,)


# per process: planners and scenes keyed by robot and config hash
_CONTEXT: dict[str, tuple[Planner, Scene]] = {}


def _context(name: str, config: Config, layouts: Layouts = ()) -> tuple[Planner, Scene]:
    key = f"{name}:{config.hash()}:{hash(layouts)}"
    if key not in _CONTEXT:
        robot = load_robot(name)
        _CONTEXT[key] = (build_planner(robot, config), build_scene(robot, config, layouts))
    planner, scene = _CONTEXT[key]
    planner.failures.clear()
    return planner, scene


def planned_paths(
    planner: Planner, method: str | Sequence[str], max_demos: int, config: Config
) -> dict[str, list[list]]:
    """End-effector paths after each t = 1..max_demos, as ``paths[t - 1]`` = the t-demo plan.

    ``method``: ``"belief"``, ``"static_own"`` (static's own selection), or ``"static"``
    or a tuple of both (belief's selection, then static on belief's pairs); returns
    ``{method: plans}``. The greedy selector is incremental (the t-demo plan is the
    first t demos of the ``max_demos`` plan), so it plans once; the other selectors
    plan each t anew.
    """
    params = config.taskplan
    methods = (method,) if isinstance(method, str) else tuple(method)
    if methods == ("static_own",):
        cost_plans = _plans(planner, max_demos, params, "static")
        return {"static_own": [[d.path for d in p] for p in cost_plans]}
    if set(methods) - {"belief", "static"}:
        raise PlannerError(f"planned_paths: unknown method(s) {methods}")
    belief = _plans(planner, max_demos, params, "belief")
    out: dict[str, list[list]] = {}
    if "belief" in methods:
        out["belief"] = [[d.path for d in p] for p in belief]
    if "static" in methods:
        if params.selector == "greedy":  # one REMP-T over the longest plan's pairs
            static = [d.path for d in on_pairs(planner, belief[-1], "static")]
            out["static"] = [static[:t] for t in range(1, max_demos + 1)]
        else:
            out["static"] = [[d.path for d in on_pairs(planner, p, "static")] for p in belief]
    return out


def _plans(planner: Planner, max_demos: int, params: Any, cost: str) -> list[list]:
    """Demos of the t-demo plan for t = 1..max_demos (one plan when greedy)."""
    if params.selector == "greedy":
        demos = select(planner, max_demos, cost, params)
        return [demos[:t] for t in range(1, max_demos + 1)]
    return [select(planner, t, cost, params) for t in range(1, max_demos + 1)]


def _measures_of_plans(
    scene: Scene, model: belief_model.BeliefModel, plans: list[list], temperature: float
) -> dict[str, list]:
    # plans[t - 1] holds t paths; when each is a prefix of the next, one pass suffices
    last = plans[-1]
    nested = all(
        len(p) == t + 1 and all(a is b for a, b in zip(p, last, strict=False))
        for t, p in enumerate(plans)
    )
    if nested:
        return measures_after_each(scene, model, last, temperature)
    out: dict[str, list] = {}
    for paths in plans:
        m = measures_after_each(scene, model, paths, temperature)
        for key, values in m.items():
            out.setdefault(key, []).append(values[-1])
    return out


def run_sim_task(
    task: SimTask,
    config: Config,
    max_demos: int,
    human: belief_model.BeliefModel | None,
    layouts: Layouts = (),
) -> dict[str, Any]:
    """Plan one task with ``config`` and measure it with the human model ``human``.

    ``human`` is the simulated participant's belief model (default: the planner's own,
    ``config.belief``). Returns ``{"task", "series": [per seed or one {iou, ...}] of
    ``task.method``, "by_method": {method: series} for every method of the task,
    "seconds", "failures"}``.
    """
    t0 = time.perf_counter()
    planner, scene = _context(task.robot, config, layouts)
    model = config.belief if human is None else human
    temperature = config.human.temperature
    by_method: dict[str, list] = {}
    if task.method in ("belief", "static", "static_own"):
        for method, plans in planned_paths(planner, task.methods, max_demos, config).items():
            by_method[method] = [_measures_of_plans(scene, model, plans, temperature)]
    elif task.method == "traversal":
        margin = config.taskplan.target_margin
        series = []
        for seed in task.seeds:
            demos = traversal_demos(planner, max_demos, seed, config.traversal, margin)
            series.append(measures_after_each(scene, model, [d.path for d in demos], temperature))
        by_method["traversal"] = series
    else:
        raise PlannerError(
            f"unknown method {task.method!r}; expected one of {'|'.join(ALL_METHODS)}"
        )
    return {
        "task": task,
        "series": by_method[task.method],
        "by_method": by_method,
        "seconds": time.perf_counter() - t0,
        "failures": list(planner.failures),
    }


def _run_star(args: tuple) -> dict[str, Any]:
    return run_sim_task(*args)


def make_sim_tasks(robots: Sequence[str], methods: Sequence[str], n_seeds: int) -> list[SimTask]:
    """Tasks per robot: belief and static in one task, static_own, traversal chunks."""
    tasks = []
    planned = tuple(m for m in ("belief", "static") if m in methods)
    for robot in robots:
        for method in methods:
            if method == "traversal":
                for i in range(0, n_seeds, TRAVERSAL_CHUNK):
                    seeds = tuple(range(i, min(i + TRAVERSAL_CHUNK, n_seeds)))
                    tasks.append(SimTask(robot, method, seeds))
            elif method in planned:
                if method == planned[0]:
                    tasks.append(SimTask(robot, method, with_methods=planned))
            else:
                tasks.append(SimTask(robot, method))
    return tasks


def run_tasks(
    jobs: Sequence[tuple],
    workers: int,
    func: Callable[[tuple], dict[str, Any]],
    on_done: Callable[[dict[str, Any]], None] | None = None,
    ray: str | None = None,
) -> list[dict[str, Any]]:
    """``func(job)`` for every job, on ``workers`` processes (or on Ray: ``ray``, see
    :func:`planner.parallel.executor`); results in the jobs' order."""
    results: list[dict[str, Any] | None] = [None] * len(jobs)
    if uses_pool(workers, ray, len(jobs)):
        with executor(workers, ray) as pool:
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
    layouts: LayoutSpec | None = None,
    human: belief_model.BeliefModel | None = None,
    ray: str | None = None,
) -> dict[str, Any]:
    """The simulation results in docs/protocol.md, section 2's shape, plus a ``"meta"`` entry.

    ``ray`` runs the tasks (and a ground truth not cached) on Ray
    (:func:`planner.parallel.executor`); the results are the same.

    ``human_gamma`` changes the simulated participant's gamma only; the planner
    keeps ``config.belief`` (the sensitivity runs at gamma / 2 and 2 gamma).
    ``human`` replaces the simulated participant's whole belief model (the planner
    keeps ``config.belief``); ``layouts`` adds ``reward_layouts``.
    """
    robots = list(config.robots if robots is None else robots)
    methods = list(methods)
    bad = set(methods) - set(ALL_METHODS)
    if bad:
        raise PlannerError(f"unknown method(s) {sorted(bad)}; expected {list(ALL_METHODS)}")
    if max_demos < 1:
        raise PlannerError(f"max_demos: expected >= 1, got {max_demos}")
    workers = config.workers if workers is None else workers
    t0 = time.perf_counter()
    configs = {name: config.for_robot(name) for name in robots}
    seeds = {
        name: configs[name].traversal.n_seeds if n_seeds is None else n_seeds for name in robots
    }
    tasks = [t for name in robots for t in make_sim_tasks([name], methods, seeds[name])]
    # ground truth first, in this process (cached on disk for the workers); layouts too
    drawn: dict[str, Layouts] = {}
    for name in robots:
        robot = load_robot(name)
        ground_truth(robot, configs[name].ground_truth.for_robot(robot), workers, ray=ray)
        drawn[name] = resolve_layouts(load_robot(name), configs[name], layouts, progress)
    jobs = []
    for task in tasks:
        cfg = configs[task.robot]
        model = human
        if human_gamma is not None:
            model = replace(human or cfg.belief, gamma=float(human_gamma))
        jobs.append((task, cfg, max_demos, model, drawn[task.robot]))
    done = [0]

    def on_done(out: dict[str, Any]) -> None:
        done[0] += 1
        if progress:
            task = out["task"]
            what = f"{task.robot} {'+'.join(task.methods)}"
            if task.seeds:
                what += f" seeds {task.seeds[0]}-{task.seeds[-1]}"
            failed = f", {len(out['failures'])} failed solve(s) skipped" if out["failures"] else ""
            progress(f"[{done[0]}/{len(jobs)}] {what} ({out['seconds']:.1f} s{failed})")

    results = run_tasks(jobs, workers, _run_star, on_done, ray=ray)

    out: dict[str, Any] = {"robots": {}}
    for name in robots:
        entry: dict[str, Any] = {}
        for method in methods:
            mine = [r for r in results if r["task"].robot == name and method in r["by_method"]]
            series = [s for r in mine for s in r["by_method"][method]]
            if method != "traversal":
                entry[method] = {k: series[0][k] for k in ("iou", "iou_queries", "reward")}
                if "reward_by_layout" in series[0]:
                    mean, se = mean_and_se(np.asarray(series[0]["reward_by_layout"]).T.tolist())
                    entry[method]["reward_layouts"] = mean
                    entry[method]["reward_layouts_se"] = se
                continue
            rec: dict[str, Any] = {}
            for key in ("iou", "iou_queries", "reward"):
                mean, se = mean_and_se([s[key] for s in series])
                rec[key], rec[f"{key}_se"] = mean, se
            if "reward_by_layout" in series[0]:
                # per layout, the mean over seeds; then mean and SE over layouts
                per_layout = np.mean([s["reward_by_layout"] for s in series], axis=0)  # (T, L)
                rec["reward_layouts"], rec["reward_layouts_se"] = mean_and_se(per_layout.T.tolist())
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
            n: (human or configs[n].belief).gamma if human_gamma is None else float(human_gamma)
            for n in robots
        },
        "human_belief": {
            n: dataclasses.asdict(human or configs[n].belief)
            | {"kind": (human or configs[n].belief).KIND}
            | ({} if human_gamma is None else {"gamma": float(human_gamma)})
            for n in robots
        },
        "methods": methods,
        "layouts": None
        if layouts is None or layouts.n == 0
        else {
            "n": layouts.n,
            "seed": layouts.seed,
            "min_distance_m": layouts.min_distance,
            "objects": "2 reachable + 2 unreachable, grid nodes, >= 0.03 m apart",
            "drawn": {n: [[o.to_dict() for o in layout] for layout in drawn[n]] for n in robots},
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
        "(traversal: mean and standard error over its seeds). With the mode 'adaptive': "
        "a simulated person whose true belief model differs from the planner's (--cases) "
        "answers a probe after each demonstration; the deployed live planner "
        "(planner.live, the server's) fits the belief model to those probes and plans the "
        "next demonstration under the fit; "
        "compared with the pre-planned belief demos shown to the same person and with an "
        "oracle told the true model, over --seeds simulated people (default 8, --full 30).",
    )
    p.add_argument(
        "mode",
        nargs="?",
        default="paper",
        choices=("paper", "adaptive"),
        help="paper: the paper's simulation (default); adaptive: adaptive calibration "
        "against pre-planned belief for a person whose model differs from the planner's",
    )
    p.add_argument("--robots", default=None, help="comma-separated, e.g. A,B,C (default: config)")
    p.add_argument(
        "--methods",
        default=",".join(METHODS),
        help="comma-separated subset of belief,static,traversal,static_own (static: "
        "belief's pairs with the static cost; static_own: static's own greedy selection)",
    )
    p.add_argument(
        "--max-demos",
        type=int,
        default=None,
        help="demonstrations (default 10; adaptive: the config's demos_per_robot, 4)",
    )
    p.add_argument("--json", type=Path, default=None, help="results JSON file to write")
    p.add_argument(
        "--plot",
        type=Path,
        default=None,
        metavar="DIR",
        help="write the figures (PNG and SVG) into DIR",
    )
    p.add_argument(
        "--plot-stem",
        default="simulation",
        help="figure file names: STEM_iou.png etc. (default simulation)",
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
        help="traversal seeds (default: the config's traversal.n_seeds, 100); adaptive: "
        "simulated people per robot and case (default 8, --full 30)",
    )
    p.add_argument(
        "--workers", type=int, default=None, help="processes (default: the config's 'workers')"
    )
    add_ray_argument(p)
    p.add_argument(
        "--human-gamma",
        type=float,
        default=None,
        help="the simulated human's gamma (the planner keeps the config's)",
    )
    p.add_argument(
        "--layouts",
        type=int,
        default=0,
        help="also report the reward over this many seeded object layouts (reward_layouts)",
    )
    p.add_argument("--layout-seed", type=int, default=0, help="seed of the layouts (default 0)")
    p.add_argument(
        "--layout-distance",
        type=float,
        default=0.05,
        help="objects at least this far (m) from the reachability boundary (default 0.05)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    a = p.add_argument_group("adaptive mode")
    a.add_argument(
        "--cases",
        default=None,
        help="the simulated person's true model, comma-separated: control (the planner's), "
        "gamma/2, 2gamma, gamma=X, weight=X, d0=X (default control,gamma/2,2gamma,weight=0.9)",
    )
    a.add_argument(
        "--fit",
        default=None,
        help="belief parameters the live planner fits to the probes, the rest fixed at the "
        "planner's (default: the deployed planner's, planner.live.LiveSettings)",
    )
    a.add_argument(
        "--candidates",
        type=int,
        default=None,
        help="candidate pairs the live planner solves per plan, 0: all (default: the "
        "deployed planner's, as CALIB_ADAPTIVE_CANDIDATES)",
    )
    a.add_argument(
        "--response",
        choices=("threshold", "bernoulli"),
        default=None,
        help="how the live planner's fit reads a probe answer (default: the deployed "
        "planner's, threshold)",
    )
    a.add_argument(
        "--prior-sd",
        type=float,
        default=None,
        help="the live planner's fit prior's standard deviation on the fitted parameters' "
        "log or logit scale (default: the deployed planner's, 0.7)",
    )
    a.add_argument(
        "--no-preplanned",
        action="store_true",
        help="the live planner without its pre-planned candidates: static trajectories "
        "screen the pairs and start their solves",
    )
    a.add_argument(
        "--lapse",
        type=float,
        default=0.05,
        help="the simulated person's lapse rate: each probe answer of {b > 0.5} flipped "
        "with this probability (default 0.05)",
    )
    a.add_argument("--full", action="store_true", help="the full run: 30 seeds (default 8)")
    a.add_argument("--no-oracle", action="store_true", help="skip the oracle (true model) rows")
    a.add_argument("--markdown", type=Path, default=None, help="tables (Markdown) to write")
    p.set_defaults(func=run_simulate)


def _split(text: str | None) -> list[str] | None:
    if text is None:
        return None
    return [s.strip() for s in text.split(",") if s.strip()]


def run_simulate(args: argparse.Namespace) -> int:
    from planner.config import load_config

    config = load_config(args.config)
    log = None if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    if args.max_demos is None:
        args.max_demos = 10
    results = simulate(
        config,
        robots=_split(args.robots),
        methods=_split(args.methods) or list(METHODS),
        max_demos=args.max_demos,
        n_seeds=args.seeds,
        workers=args.workers,
        human_gamma=args.human_gamma,
        progress=log,
        layouts=LayoutSpec(args.layouts, args.layout_seed, args.layout_distance),
        ray=args.ray,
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

        measures = ["iou", "reward", "iou_queries"]
        if args.layouts > 0:
            measures.append("reward_layouts")
        for path in plot_simulation(results, args.plot, measures=measures, stem=args.plot_stem):
            if log:
                log(f"wrote {path}")
    return 0


def write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    tmp.write_text(text)
    tmp.replace(path)
