"""The stimulus bundle of docs/protocol.md, sections 4 and 10, generated from one config.

``generate_bundle(config)`` plans every robot x condition and returns the
bundle as a plain dict. Work is split into tasks (one per robot for belief and
static together, since static demonstrates belief's pairs with the static cost;
one for the traversal pool, the ``traversal_draws`` draws participants are given, of
seeds ``traversal.seed + k``; the reference seeds ``0 .. traversal.n_seeds - 1`` in
chunks) run on a process pool; every task is a pure function of its inputs, so the
result does not depend on the number of processes or on their scheduling. Floats are
rounded to 6 decimals before hashing and writing.

Every demo set a participant can see (belief, static, each draw) is measured with the
simulated participant of ``planner simulate`` (:func:`planner.simulation.measures_after_each`):
grid and query-point IoU and the expected reward after its T demos. The reference seeds
are planned but never animated, and measured the same way (the reward at T only); each
draw's percentiles among them, and whether the pool's means lie within 2 standard errors
of theirs, go into the bundle (a pool whose grid IoU lies outside gives a warning, in
``warnings``).
"""

from __future__ import annotations

import hashlib
import math
import os
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, wait
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

import numpy as np

from planner import PlannerError, __version__
from planner.animation import animate
from planner.body import body_footprint
from planner.config import Config, canonical_json
from planner.parallel import executor, uses_pool
from planner.reachability import cache_dir, ground_truth
from planner.remp import build_remp
from planner.robot import Robot, load_robot
from planner.stimuli import MEASURES, SCHEMA, Bundle
from planner.taskplan import Demo, Planner, on_pairs, select, start_set, target_set
from planner.traversal import traversal_demos

if TYPE_CHECKING:
    from planner.simulation import Scene

DECIMALS = 6
SEED_CHUNK = 25  # reference seeds per task
HEARTBEAT_S = 5.0  # most seconds between two progress lines during long work
WITHIN_SE = 2.0  # the pool's mean must lie within this many standard errors of the reference
WARNED_MEASURE = "iou"  # the measure whose check warns (the others are recorded beside it)

# Progress is written from a thread while the pools fork their workers: no fork happens in
# the middle of a write, so no child inherits the stream's lock held.
_OUTPUT = threading.Lock()
os.register_at_fork(
    before=_OUTPUT.acquire, after_in_parent=_OUTPUT.release, after_in_child=_OUTPUT.release
)


# -- planning context per process ------------------------------------------------------
_PLANNERS: dict[str, Planner] = {}


def build_planner(robot: Robot, config: Config, cache: Path | None = None) -> Planner:
    """Ground truth (cached), REMP, S and G for one robot under its config. REMP's compiled
    NLP functions are used where the cache has them (planner.compiled: the same solutions).
    ``cache``: the cache directory (default: :func:`planner.reachability.cache_dir`)."""
    directory = cache_dir() if cache is None else cache
    gt = ground_truth(robot, config.ground_truth.for_robot(robot), directory=directory)
    remp = build_remp(robot, config.remp)
    remp.load_compiled(directory)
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


def draw_seeds(config: Config) -> list[int]:
    """The seeds of the traversal pool: ``traversal.seed + k`` for draw k."""
    return [config.traversal.seed + k for k in range(config.traversal_draws)]


@dataclass(frozen=True)
class Task:
    """One unit of work. ``kinds``: the planned conditions a belief/static task yields;
    a traversal task plans ``seeds``: the pool's draws (``draws``, animated for the
    participants) or reference seeds (measured only)."""

    robot: str
    kind: str  # "belief" | "static" | "traversal"
    seeds: tuple[int, ...] = ()  # traversal
    draws: bool = False  # traversal: these seeds are the participants' pool
    kinds: tuple[str, ...] = ()  # belief/static task: the conditions it plans

    @property
    def label(self) -> str:
        if self.kind != "traversal":
            return f"{self.robot} {'+'.join(self.kinds or (self.kind,))}"
        part = "draws" if self.draws else "reference seeds"
        span = f"{self.seeds[0]}-{self.seeds[-1]}" if self.seeds else "none"
        return f"{self.robot} traversal {part} {span}"


def _measured(scene: Scene, config: Config, paths: Sequence[np.ndarray]) -> dict[str, Any]:
    """A demo set's grid IoU after each demo (``iou_after``) and its simulated figures
    after all of them (``simulated``), for the simulated participant of ``planner
    simulate``."""
    from planner.simulation import measures_after_each  # it builds on this module

    each = measures_after_each(scene, config.belief, paths, config.human.temperature, rewards=False)
    last = measures_after_each(scene, config.belief, paths, config.human.temperature, True)
    return {
        "iou_after": each["iou"],
        "simulated": {key: last[key][0] for key in MEASURES},
    }


def run_task(task: Task, config: Config, scene: Scene | None = None) -> dict[str, Any]:
    """Plan one task and measure it on ``scene`` (default: the robot's, built here);
    returns plain arrays and figures (picklable)."""
    from planner.simulation import build_scene  # it builds on this module

    t0 = time.perf_counter()
    planner = _planner(task.robot, config)
    if scene is None:
        scene = build_scene(planner.robot, config)
    out: dict[str, Any] = {"task": task}
    n = config.demos_per_robot
    if task.kind in ("belief", "static"):
        # static shows belief's (start, target) pairs in belief's order, static cost
        belief = select(planner, n, "belief", config.taskplan)
        plans = {"belief": belief}
        if "static" in (task.kinds or (task.kind,)):
            plans["static"] = on_pairs(planner, belief, "static")
        out["plans"] = {
            kind: {
                "demos": [_demo_record(d) for d in demos],
                **_measured(scene, config, [d.path for d in demos]),
            }
            for kind, demos in plans.items()
            if kind in (task.kinds or (task.kind,))
        }
    else:
        margin = config.taskplan.target_margin
        draws = [traversal_demos(planner, n, s, config.traversal, margin) for s in task.seeds]
        if task.draws:
            out["draws"] = [
                {
                    "seed": seed,
                    "demos": [_demo_record(d) for d in demos],
                    **_measured(scene, config, [d.path for d in demos]),
                }
                for seed, demos in zip(task.seeds, draws, strict=True)
            ]
        else:
            # the reference seeds: measured only (no animation; the reward at T alone)
            out["reference"] = [
                _measured(scene, config, [d.path for d in demos]) for demos in draws
            ]
    out["failures"] = list(planner.failures)
    out["seconds"] = time.perf_counter() - t0
    return out


def _run_task_star(args: tuple[Task, Config, Scene]) -> dict[str, Any]:
    return run_task(*args)


# -- progress ------------------------------------------------------------------------------
class Progress:
    """A one-line bar on a terminal, plain lines otherwise (both on ``stream``).

    Inside :meth:`working`, a line saying what is being done is written whenever
    ``heartbeat_s`` seconds pass without one, so long work (the PR2's first ground truth,
    a pool of long tasks) never goes quiet.
    """

    def __init__(
        self,
        total: int,
        stream: TextIO | None = None,
        enabled: bool = True,
        heartbeat_s: float = HEARTBEAT_S,
    ):
        self.total, self.done = total, 0
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.t0 = time.perf_counter()
        self.heartbeat_s = heartbeat_s
        self.doing = ""
        self._last = self.t0

    def _write(self, text: str) -> None:
        with _OUTPUT:
            self.stream.write(text)
            self.stream.flush()
            self._last = time.perf_counter()

    def message(self, text: str) -> None:
        if not self.enabled:
            return
        self._write(("\r\033[K" if self.tty else "") + f"{text}\n")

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
            self._write(f"\r\033[K[{bar}] {self.done}/{self.total} {label} ({elapsed:.1f} s){end}")
        else:
            self._write(f"[{self.done}/{self.total}] {label} ({elapsed:.1f} s)\n")

    @contextmanager
    def working(self, doing: str) -> Iterator[None]:
        """While the block runs, say every ``heartbeat_s`` seconds that ``doing`` (or what
        :attr:`doing` was changed to) is still under way."""
        self.doing = doing
        if not self.enabled:
            yield
            return
        stop = threading.Event()

        def beat() -> None:
            while not stop.wait(min(1.0, self.heartbeat_s / 4)):
                now = time.perf_counter()
                if now - self._last >= self.heartbeat_s:
                    line = f"... {self.doing} ({now - self.t0:.1f} s)"
                    self._write(f"\r\033[K{line}" if self.tty else f"{line}\n")

        thread = threading.Thread(target=beat, name="progress", daemon=True)
        thread.start()
        try:
            yield
        finally:
            stop.set()
            thread.join()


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


def _robot_static(robot: Robot, config: Config, scene: Scene) -> dict[str, Any]:
    gt = ground_truth(robot, config.ground_truth.for_robot(robot))
    objects = scene.objects
    n_reachable = sum(o.reachable for o in objects)
    if n_reachable != 2 or len(objects) != 4:
        raise PlannerError(
            f"robot {robot.name}: expected 4 objects with exactly 2 reachable, got "
            f"{len(objects)} with {n_reachable} reachable"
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
            for i, (p, r) in enumerate(zip(scene.query_points, scene.query_truth, strict=True))
        ],
        "objects": [o.to_dict() for o in objects],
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
        rcfg = config.for_robot(name)
        for kind in config.conditions:
            if kind != "traversal":
                if kind == planned[0]:  # one task plans belief and static together
                    tasks.append(Task(name, kind, kinds=planned))
                continue
            tasks.append(Task(name, "traversal", tuple(draw_seeds(rcfg)), draws=True))
            seeds = list(range(rcfg.traversal.n_seeds))
            for i in range(0, len(seeds), SEED_CHUNK):
                tasks.append(Task(name, "traversal", tuple(seeds[i : i + SEED_CHUNK])))
    return tasks


def _task_line(out: dict[str, Any]) -> str:
    failed = len(out["failures"])
    note = f", {failed} candidate solve(s) failed and were skipped" if failed else ""
    return f"{out['task'].label} ({out['seconds']:.1f} s{note})"


def percentile_of(value: float, reference: Sequence[float]) -> float:
    """The percentage of ``reference`` below ``value``, ties counting half (0 to 100)."""
    ref = np.asarray(reference, dtype=float)
    if ref.size == 0:
        raise PlannerError("percentile_of: no reference values")
    below = np.count_nonzero(ref < value) + 0.5 * np.count_nonzero(ref == value)
    return float(100.0 * below / ref.size)


def _spread(values: Sequence[float]) -> dict[str, Any]:
    """Mean, SD (n - 1) and standard error of ``values`` (SD and SE None below 2)."""
    a = np.asarray(values, dtype=float)
    sd = float(a.std(ddof=1)) if a.size > 1 else None
    return {
        "mean": float(a.mean()),
        "sd": sd,
        "se": None if sd is None else sd / math.sqrt(a.size),
        "n": int(a.size),
    }


def traversal_condition(
    name: str,
    robot: Robot,
    config: Config,
    draws: Sequence[dict[str, Any]],
    reference: Sequence[dict[str, Any]],
) -> tuple[dict[str, Any], list[str]]:
    """The traversal condition of one robot's bundle entry (the pool with each draw's
    figures and percentile, the reference seeds' figures, the pool against them) and the
    warnings it gives."""
    t = config.demos_per_robot
    curves = np.array([r["iou_after"] for r in reference])  # (n_seeds, T)
    at_t = {key: [r["simulated"][key] for r in reference] for key in MEASURES}
    pool = []
    for record in draws:
        demos = [
            _demo_json(robot, rec, record["iou_after"][i], config)
            for i, rec in enumerate(record["demos"])
        ]
        simulated = record["simulated"]
        percentile = {key: percentile_of(simulated[key], at_t[key]) for key in at_t}
        pool.append(
            {
                "seed": record["seed"],
                "simulated": simulated,
                "percentile": percentile,
                "demos": demos,
            }
        )
    ref = {key: _spread(values) for key, values in at_t.items()}
    mine = {key: _spread([d["simulated"][key] for d in pool]) for key in MEASURES}
    check: dict[str, Any] = {"within_se": WITHIN_SE, "warned_measure": WARNED_MEASURE}
    for key in MEASURES:
        se = ref[key]["se"]
        if se is None:
            check[key] = {"deviation_se": None, "within": None, "note": "fewer than 2 seeds"}
            continue
        deviation = (mine[key]["mean"] - ref[key]["mean"]) / se if se > 0 else 0.0
        check[key] = {"deviation_se": deviation, "within": abs(deviation) <= WITHIN_SE}
    warnings: list[str] = []
    if check[WARNED_MEASURE]["within"] is False:
        deviation, se = check[WARNED_MEASURE]["deviation_se"], ref[WARNED_MEASURE]["se"]
        theirs = ref[WARNED_MEASURE]["mean"]
        warnings.append(
            f"robot {name}: the traversal pool's mean grid IoU at T = {t} is "
            f"{mine[WARNED_MEASURE]['mean']:.3f} over {len(pool)} draws, outside the "
            f"{len(reference)} reference seeds' mean {theirs:.3f} +- {WITHIN_SE:g} SE "
            f"({theirs - WITHIN_SE * se:.3f} to {theirs + WITHIN_SE * se:.3f}), "
            f"{deviation:+.1f} SE: the draws participants see "
            f"{'flatter' if deviation > 0 else 'understate'} traversal (more draws with "
            f"traversal_draws, or another traversal.seed)"
        )
    mean, se_curve = curves.mean(axis=0), curves.std(axis=0, ddof=1) / np.sqrt(len(curves))
    condition = {
        "seed": config.traversal.seed,
        "simulated_iou_mean": mean,
        "simulated_iou_se": se_curve,
        "reference": {"seeds": [0, len(reference) - 1], **ref},
        "pool": {"n_draws": len(pool), **mine, "check": check},
        "draws": pool,
    }
    return condition, warnings


def generate_bundle(
    config: Config,
    workers: int | None = None,
    progress: Progress | None = None,
    ray: str | None = None,
) -> dict[str, Any]:
    """Plan every robot x condition of ``config``; the docs/protocol.md, section 4 bundle.
    ``ray``: the tasks on Ray (:func:`planner.parallel.executor`), the same bundle."""
    from planner.simulation import build_scene  # it builds on this module

    workers = config.workers if workers is None else workers
    t0 = time.perf_counter()
    robots = {name: load_robot(name) for name in config.robots}
    named: dict[str, str] = {}
    for name, robot in robots.items():  # a robots entry may be a file: the bundle names it
        if robot.name in named:
            raise PlannerError(
                f"config robots: {named[robot.name]!r} and {name!r} are both robot {robot.name}"
            )
        named[robot.name] = name
        if robot.is_3d:
            raise PlannerError(
                f"config robots: {name!r} has a 3D workspace; the participant's page draws "
                "robots on a plane, so stimuli are generated for 2D robots only (3D robots "
                "run in planner simulate, sensitivity, exact and tune)"
            )
    tasks = make_tasks(config)
    progress = progress or Progress(len(tasks) + len(robots), enabled=False)

    # ground truth first (cached; the PR2's computation uses the pool itself)
    gt_seconds: dict[str, float] = {}
    scenes: dict[str, Scene] = {}
    for name, robot in robots.items():
        with progress.working(f"{name} ground truth"):
            gt = ground_truth(robot, config.ground_truth.for_robot(robot), workers=workers, ray=ray)
            scenes[name] = build_scene(robot, config.for_robot(name))
        gt_seconds[name] = 0.0 if gt.cached else gt.seconds
        progress.step(f"{name} ground truth ({'cached' if gt.cached else f'{gt.seconds:.1f} s'})")

    results: dict[Task, dict[str, Any]] = {}
    jobs = [(task, config.for_robot(task.robot), scenes[task.robot]) for task in tasks]
    with progress.working(f"planning: {len(jobs)} tasks left"):
        if uses_pool(workers, ray, len(jobs)):
            with executor(workers, ray) as pool:
                futures = {pool.submit(_run_task_star, job): job[0] for job in jobs}
                pending = set(futures)
                while pending:
                    done, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in done:
                        out = fut.result()
                        results[futures[fut]] = out
                        progress.step(_task_line(out))
                    progress.doing = f"planning: {len(pending)} tasks left"
        else:
            for i, job in enumerate(jobs):
                progress.doing = f"planning {job[0].label} ({len(jobs) - i} tasks left)"
                out = run_task(*job)
                results[job[0]] = out
                progress.step(_task_line(out))

    bundle_robots: dict[str, Any] = {}
    warnings: list[str] = []
    for name, robot in robots.items():
        rcfg = config.for_robot(name)
        entry = _robot_static(robot, rcfg, scenes[name])
        conditions: dict[str, Any] = {}
        for kind in config.conditions:
            if kind == "traversal":
                mine = [t for t in tasks if t.robot == name and t.kind == kind]
                draws = next(results[t]["draws"] for t in mine if t.draws)
                reference = [r for t in mine if not t.draws for r in results[t]["reference"]]
                conditions[kind], robot_warnings = traversal_condition(
                    name, robot, rcfg, draws, reference
                )
                warnings += robot_warnings
                continue
            task = next(t for t in tasks if t.robot == name and kind in t.kinds)
            main = results[task]["plans"][kind]
            conditions[kind] = {
                "simulated": main["simulated"],
                "demos": [
                    _demo_json(robot, rec, main["iou_after"][i], rcfg)
                    for i, rec in enumerate(main["demos"])
                ],
            }
        entry["conditions"] = conditions
        bundle_robots[robot.name] = entry

    bundle: dict[str, Any] = {
        "schema": SCHEMA,
        "config_hash": config_hash(config),
        "content_hash": "",
        "planner_version": __version__,
        "hyperparameters": config.to_dict(),
        "demos_per_robot": config.demos_per_robot,
        "robots": bundle_robots,
        "warnings": warnings,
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
