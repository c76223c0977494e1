"""The stimulus bundle of docs/protocol.md, section 4, generated from one config.

``generate_bundle(config)`` plans every robot x condition and returns the
bundle as a plain dict. Work is split into tasks (one per robot for belief and
static together, since static demonstrates belief's pairs with the static cost;
traversal statistics split in chunks of seeds) run on a process pool; every
task is a pure function of its inputs, so the result does not depend on the
number of processes or on their scheduling. Floats are rounded to 6 decimals
before hashing and writing.
"""

from __future__ import annotations

import hashlib
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Any, TextIO

import numpy as np

from planner import PlannerError, __version__
from planner.animation import animate
from planner.body import body_footprint
from planner.config import Config, canonical_json
from planner.reachability import cache_dir, classify_points, ground_truth, query_points
from planner.remp import build_remp
from planner.robot import Robot, load_robot
from planner.stimuli import SCHEMA, Bundle
from planner.taskplan import Demo, Planner, on_pairs, select, start_set, target_set
from planner.traversal import iou_curve, traversal_demos

DECIMALS = 6
SEED_CHUNK = 50


# -- planning context per process ------------------------------------------------------
_PLANNERS: dict[str, Planner] = {}


def build_planner(robot: Robot, config: Config) -> Planner:
    """Ground truth (cached), REMP, S and G for one robot under its config. REMP's compiled
    NLP functions are used where the cache has them (planner.compiled: the same solutions)."""
    gt = ground_truth(robot, config.ground_truth.resolution[robot.name])
    remp = build_remp(robot, config.remp)
    remp.load_compiled(cache_dir())
    starts = start_set(robot, config.taskplan, config.seed)
    targets, target_q = target_set(robot, gt, starts, config.taskplan)
    return Planner(robot, remp, gt, config.belief, starts, targets, target_q)


def _planner(name: str, config: Config) -> Planner:
    key = f"{name}:{config.hash()}"
    if key not in _PLANNERS:
        _PLANNERS[key] = build_planner(load_robot(name), config)
    planner = _PLANNERS[key]
    planner.begin()
    return planner


def _demo_record(demo: Demo) -> dict[str, Any]:
    return {
        "start_q": demo.start_q,
        "target": demo.target,
        "q": demo.result.q,
        "ee": demo.result.ee,
        "solver": demo.result.solver_stats(),
    }


@dataclass(frozen=True)
class Task:
    """One unit of work. ``kinds``: the planned conditions a belief/static task yields."""

    robot: str
    kind: str  # "belief" | "static" | "traversal"
    seeds: tuple[int, ...] = ()  # traversal statistics
    draw: bool = False  # traversal: also plan the participants' draw
    kinds: tuple[str, ...] = ()  # belief/static task: the conditions it plans

    @property
    def label(self) -> str:
        if self.kind != "traversal":
            return f"{self.robot} {'+'.join(self.kinds or (self.kind,))}"
        part = f"seeds {self.seeds[0]}-{self.seeds[-1]}" if self.seeds else "draw"
        return f"{self.robot} traversal {part}"


def run_task(task: Task, config: Config) -> dict[str, Any]:
    """Plan one task; returns plain arrays and statistics (picklable)."""
    t0 = time.perf_counter()
    planner = _planner(task.robot, config)
    out: dict[str, Any] = {"task": task}
    n = config.demos_per_robot
    if task.kind in ("belief", "static"):
        # static shows belief's (start, target) pairs in belief's order, static cost
        belief = select(planner, n, "belief", config.taskplan)
        plans = {"belief": belief}
        if "static" in (task.kinds or (task.kind,)):
            plans["static"] = on_pairs(planner, belief, "static")
        out["plans"] = {
            kind: {"demos": [_demo_record(d) for d in demos], "iou": iou_curve(planner, demos)}
            for kind, demos in plans.items()
            if kind in (task.kinds or (task.kind,))
        }
    else:
        margin = config.taskplan.target_margin
        out["curves"] = [
            iou_curve(planner, traversal_demos(planner, n, s, config.traversal, margin))
            for s in task.seeds
        ]
        if task.draw:
            demos = traversal_demos(planner, n, config.traversal.seed, config.traversal, margin)
            out["demos"] = [_demo_record(d) for d in demos]
            out["iou"] = iou_curve(planner, demos)
    out["failures"] = list(planner.failures)
    out["seconds"] = time.perf_counter() - t0
    return out


def _run_task_star(args: tuple[Task, Config]) -> dict[str, Any]:
    return run_task(*args)


# -- progress ------------------------------------------------------------------------------
class Progress:
    """A one-line bar on a terminal, plain lines otherwise (both on ``stream``)."""

    def __init__(self, total: int, stream: TextIO | None = None, enabled: bool = True):
        self.total, self.done = total, 0
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.t0 = time.perf_counter()

    def message(self, text: str) -> None:
        if not self.enabled:
            return
        if self.tty:
            self.stream.write("\r\033[K")
        self.stream.write(f"{text}\n")
        self.stream.flush()

    def step(self, label: str) -> None:
        self.done += 1
        if not self.enabled:
            return
        elapsed = time.perf_counter() - self.t0
        if self.tty:
            width = 30
            filled = int(width * self.done / max(self.total, 1))
            bar = "#" * filled + "." * (width - filled)
            end = "\n" if self.done == self.total else ""
            self.stream.write(
                f"\r\033[K[{bar}] {self.done}/{self.total} {label} ({elapsed:.1f} s){end}"
            )
        else:
            self.stream.write(f"[{self.done}/{self.total}] {label} ({elapsed:.1f} s)\n")
        self.stream.flush()


# -- assembly ------------------------------------------------------------------------------
def rounded(value: Any) -> Any:
    """Plain JSON types with floats rounded to :data:`DECIMALS` (and -0.0 made 0.0)."""
    if isinstance(value, dict):
        return {str(k): rounded(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [rounded(v) for v in value]
    if isinstance(value, np.ndarray):
        return rounded(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        if not np.isfinite(value):
            raise PlannerError(f"non-finite number in the bundle: {value}")
        return round(float(value), DECIMALS) + 0.0
    return value


def _without_seconds(value: Any) -> Any:
    if isinstance(value, dict):
        return {
            k: _without_seconds(v)
            for k, v in value.items()
            if not (k == "seconds" and "iterations" in value)
        }
    if isinstance(value, list):
        return [_without_seconds(v) for v in value]
    return value


def content_hash(bundle: dict[str, Any]) -> str:
    """sha256 of the canonical bundle without ``content_hash`` and the solver's seconds."""
    body = {k: v for k, v in bundle.items() if k != "content_hash"}
    return hashlib.sha256(canonical_json(_without_seconds(body)).encode()).hexdigest()


def config_hash(config: Config) -> str:
    robots = {name: load_robot(name).sha256 for name in config.robots}
    text = canonical_json(
        {"config": config.to_dict(), "robots": robots, "planner_version": __version__}
    )
    return hashlib.sha256(text.encode()).hexdigest()


def _demo_json(
    robot: Robot, record: dict[str, Any], iou_after: float, config: Config
) -> dict[str, Any]:
    anim = animate(robot, record["q"], config.animation)
    return {
        "start_q": record["start_q"],
        "target": record["target"],
        "q": record["q"],
        "ee": record["ee"],
        "frames": anim.frames,
        "fps": anim.fps,
        "duration_s": anim.duration_s,
        "solver": record["solver"],
        "simulated_iou_after": iou_after,
    }


def _robot_static(robot: Robot, config: Config) -> dict[str, Any]:
    gt = ground_truth(robot, config.ground_truth.resolution[robot.name])
    qp = query_points(robot)
    q_reach = classify_points(robot, qp)
    objects = robot.objects
    o_reach = classify_points(robot, np.array([[o["x"], o["y"]] for o in objects]))
    if int(o_reach.sum()) != 2 or len(objects) != 4:
        raise PlannerError(
            f"robot {robot.name}: expected 4 objects with exactly 2 reachable, got "
            f"{len(objects)} with {int(o_reach.sum())} reachable"
        )
    out: dict[str, Any] = {
        "kind": robot.kind,
        "joint_names": robot.joint_names,
        "joint_limits": [list(lim) for lim in robot.joint_limits],
        "links": robot.links,
        "workspace": robot.workspace,
        "grid": {"x": gt.xs, "y": gt.ys, "reachable": gt.reachable.astype(int)},
        "query_points": [
            {"index": i, "x": p[0], "y": p[1], "reachable": bool(r)}
            for i, (p, r) in enumerate(zip(qp, q_reach, strict=True))
        ],
        "objects": [
            {"id": o["id"], "x": o["x"], "y": o["y"], "color": o["color"], "reachable": bool(r)}
            for o, r in zip(objects, o_reach, strict=True)
        ],
    }
    footprint = body_footprint(robot)
    if footprint:
        out["body"] = footprint
    return out


def make_tasks(config: Config) -> list[Task]:
    tasks: list[Task] = []
    # the PR2 first: its tasks are the longest, so the pool finishes together
    planned = tuple(k for k in ("belief", "static") if k in config.conditions)
    for name in sorted(config.robots, key=lambda n: (load_robot(n).kind != "pr2", n)):
        for kind in config.conditions:
            if kind != "traversal":
                if kind == planned[0]:  # one task plans belief and static together
                    tasks.append(Task(name, kind, kinds=planned))
                continue
            seeds = list(range(config.for_robot(name).traversal.n_seeds))
            chunks = [tuple(seeds[i : i + SEED_CHUNK]) for i in range(0, len(seeds), SEED_CHUNK)]
            for k, chunk in enumerate(chunks or [()]):
                tasks.append(Task(name, "traversal", chunk, draw=(k == 0)))
    return tasks


def _task_line(out: dict[str, Any]) -> str:
    failed = len(out["failures"])
    note = f", {failed} candidate solve(s) failed and were skipped" if failed else ""
    return f"{out['task'].label} ({out['seconds']:.1f} s{note})"


def generate_bundle(
    config: Config,
    workers: int | None = None,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Plan every robot x condition of ``config``; the docs/protocol.md, section 4 bundle."""
    workers = config.workers if workers is None else workers
    t0 = time.perf_counter()
    robots = {name: load_robot(name) for name in config.robots}
    tasks = make_tasks(config)
    progress = progress or Progress(len(tasks) + len(robots), enabled=False)

    # ground truth first (cached; the PR2's computation uses the pool itself)
    gt_seconds: dict[str, float] = {}
    for name, robot in robots.items():
        gt = ground_truth(robot, config.ground_truth.resolution[name], workers=workers)
        gt_seconds[name] = 0.0 if gt.cached else gt.seconds
        progress.step(f"{name} ground truth ({'cached' if gt.cached else f'{gt.seconds:.1f} s'})")

    results: dict[Task, dict[str, Any]] = {}
    jobs = [(task, config.for_robot(task.robot)) for task in tasks]
    if workers > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = {pool.submit(_run_task_star, job): job[0] for job in jobs}
            for fut in as_completed(futures):
                out = fut.result()
                results[futures[fut]] = out
                progress.step(_task_line(out))
    else:
        for job in jobs:
            out = run_task(*job)
            results[job[0]] = out
            progress.step(_task_line(out))

    bundle_robots: dict[str, Any] = {}
    for name, robot in robots.items():
        rcfg = config.for_robot(name)
        entry = _robot_static(robot, rcfg)
        conditions: dict[str, Any] = {}
        for kind in config.conditions:
            if kind == "traversal":
                mine = [t for t in tasks if t.robot == name and t.kind == kind]
                main = results[next(t for t in mine if t.draw)]
            else:
                task = next(t for t in tasks if t.robot == name and kind in t.kinds)
                main = results[task]["plans"][kind]
            demos = [
                _demo_json(robot, rec, main["iou"][i], rcfg) for i, rec in enumerate(main["demos"])
            ]
            cond: dict[str, Any] = {"demos": demos}
            if kind == "traversal":
                curves = np.array([c for t in mine for c in results[t]["curves"]])
                cond = {
                    "seed": rcfg.traversal.seed,
                    "simulated_iou_mean": curves.mean(axis=0),
                    "simulated_iou_se": curves.std(axis=0, ddof=1) / np.sqrt(len(curves)),
                    "demos": demos,
                }
            conditions[kind] = cond
        entry["conditions"] = conditions
        bundle_robots[name] = entry

    bundle: dict[str, Any] = {
        "schema": SCHEMA,
        "config_hash": config_hash(config),
        "content_hash": "",
        "planner_version": __version__,
        "hyperparameters": config.to_dict(),
        "demos_per_robot": config.demos_per_robot,
        "robots": bundle_robots,
    }
    bundle = rounded(bundle)
    bundle["content_hash"] = content_hash(bundle)
    # Never write a bundle that the study's own contract would refuse to read.
    Bundle.from_json(bundle)
    progress.message(
        f"bundle {bundle['content_hash'][:12]} in {time.perf_counter() - t0:.1f} s "
        f"(ground truth computed: {sum(gt_seconds.values()):.1f} s)"
    )
    return bundle
