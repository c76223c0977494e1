"""Grid search over the planner's hyper-parameters (paper, "Implementation").

The objective is belief's simulated IoU over the workspace grid after T = 4
demonstrations, averaged over the robots, with the simulated human's model
(``belief``: gamma, d0, weight) held fixed at the base config's values: gamma
belongs to the human, and tuning it would change the human to flatter the
planner. The grid covers REMP's alpha, beta, lambda and N (``remp.n_waypoints``)
and task planning's a1 and a2 (see :data:`DEFAULT_GRID`); every robot shares one
set of values.

Each finished grid point is appended as one JSON line to
``RESULTS_DIR/points.jsonl`` (with the base config's hash), so an interrupted
search resumes where it stopped; points are spread over a process pool, and the
winner (highest objective, ties to the earlier grid point) does not depend on
the number of processes. The winner is written into a new versioned config
(``planner/configs/tuned-v1.json`` by default) with a ``tuned_from`` record of
the grid, the objective and the base config.
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from planner import PlannerError, simulation
from planner.config import Config, canonical_json, from_dict, load_config
from planner.parallel import add_ray_argument
from planner.simulation import SimTask, run_sim_task, run_tasks, write_atomic

__all__ = [
    "DEFAULT_GRID",
    "TUNED_PARAMS",
    "grid_points",
    "apply_point",
    "evaluate_point",
    "load_done",
    "tune",
    "best_point",
    "tuned_config",
    "add_parser",
]

# Stages of section.field -> candidate values; the grid is the union of the stages'
# products (duplicates once). lambda is a single value on purpose: REMP's objective
# alpha * C + (1 / lambda) * S has the argmin of (alpha * lambda) * C + S, so the grid
# over alpha covers alpha * lambda; a grid over both would repeat points. The ranges
# come from a coarser first search (docs/simulation.md): N = 20 beat 12, a2 = 0.15 beat
# 0.3 and a1 = 0.4 beat 0.15 there, so this grid refines around them.
GridSpec = Mapping[str, Sequence[Any]] | Sequence[Mapping[str, Sequence[Any]]]

DEFAULT_GRID: list[dict[str, list[Any]]] = [
    {
        "remp.alpha": [0.3, 1.0, 3.0, 10.0],
        "remp.beta": [2.0, 5.0],
        "remp.lam": [1.0],
        "remp.n_waypoints": [20],
        "taskplan.a1": [0.4, 0.6],
        "taskplan.a2": [0.1, 0.15],
    },
]

TUNED_PARAMS = tuple(DEFAULT_GRID[0])

T_OBJECTIVE = 4


def grid_points(grid: GridSpec) -> list[dict[str, Any]]:
    """Every combination, in a fixed order: stage by stage, each stage's keys in order
    (last key fastest); a point already listed by an earlier stage is not repeated."""
    stages = [grid] if isinstance(grid, Mapping) else list(grid)
    points: list[dict[str, Any]] = []
    seen: set[str] = set()
    for stage in stages:
        keys = list(stage)
        for key in keys:
            section, _, name = key.partition(".")
            if not name or section not in ("remp", "taskplan"):
                raise PlannerError(f"grid key {key!r}: expected remp.FIELD or taskplan.FIELD")
            if not stage[key]:
                raise PlannerError(f"grid key {key!r}: no values")
        for combo in itertools.product(*stage.values()):
            point = dict(zip(keys, combo, strict=True))
            if point_key(point) not in seen:
                seen.add(point_key(point))
                points.append(point)
    return points


def _grid_json(grid: GridSpec) -> Any:
    if isinstance(grid, Mapping):
        return {k: list(v) for k, v in grid.items()}
    return [_grid_json(stage) for stage in grid]


def point_key(point: Mapping[str, Any]) -> str:
    return canonical_json(dict(point))


def apply_point(config: Config, point: Mapping[str, Any]) -> Config:
    """``config`` with the grid point's values (per-robot overrides kept)."""
    raw = config.to_dict()
    for key, value in point.items():
        section, _, name = key.partition(".")
        if name not in raw.get(section, {}):
            raise PlannerError(f"grid key {key!r}: no such config field")
        raw[section][name] = value
    return from_dict(raw)


def evaluate_point(
    point: Mapping[str, Any],
    base: Config,
    robots: Sequence[str],
    n_demos: int = T_OBJECTIVE,
    base_hash: str | None = None,
) -> dict[str, Any]:
    """Belief's simulated IoU after ``n_demos`` demos for each robot at one grid point.

    ``base_hash`` is the record's key (default: :func:`search_hash` of ``base`` now).
    """
    t0 = time.perf_counter()
    config = apply_point(base, point)
    iou: dict[str, float | None] = {}
    errors: dict[str, str] = {}
    failures = 0
    for name in robots:
        try:
            out = run_sim_task(SimTask(name, "belief"), config.for_robot(name), n_demos, None)
        except PlannerError as exc:  # e.g. a2 so large that G is too small
            iou[name] = None
            errors[name] = str(exc)
            continue
        iou[name] = float(out["series"][0]["iou"][n_demos - 1])
        failures += len(out["failures"])
    # a grid point is never seen twice: drop its planners (CasADi solvers) to bound memory
    simulation._CONTEXT.clear()
    values = [v for v in iou.values() if v is not None]
    objective = sum(values) / len(robots) if len(values) == len(robots) else None
    return {
        "point": dict(point),
        "key": point_key(point),
        "base_hash": search_hash(base) if base_hash is None else base_hash,
        "iou": iou,
        "objective": objective,
        "errors": errors,
        "failed_solves": failures,
        "seconds": round(time.perf_counter() - t0, 2),
    }


def _evaluate_star(args: tuple) -> dict[str, Any]:
    return evaluate_point(*args)


def planner_fingerprint() -> str:
    """sha256 of the planner's code and robot files: results of another planner never mix."""
    here = Path(__file__).parent
    h = hashlib.sha256()
    skip = {"tune.py", "plots.py", "cli.py", "__main__.py"}
    for path in sorted([*here.glob("*.py"), *(here / "robots").glob("*.json")]):
        if path.name not in skip:
            h.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def search_hash(base: Config) -> str:
    """What a finished point's result depends on: the base config and the planner's code."""
    return hashlib.sha256(f"{base.hash()}:{planner_fingerprint()}".encode()).hexdigest()


def load_done(path: Path, base_hash: str) -> dict[str, dict[str, Any]]:
    """Finished points of this base config from a results file (a torn last line is skipped)."""
    done: dict[str, dict[str, Any]] = {}
    if not path.is_file():
        return done
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if rec.get("base_hash") == base_hash:
            done[rec["key"]] = rec
    return done


def best_point(records: Sequence[Mapping[str, Any]]) -> Mapping[str, Any]:
    """The record with the highest objective; ties go to the earliest (grid order)."""
    best = None
    for rec in records:
        if rec["objective"] is None:
            continue
        if best is None or rec["objective"] > best["objective"]:
            best = rec
    if best is None:
        raise PlannerError("no grid point could be evaluated on every robot")
    return best


def tune(
    base: Config,
    grid: GridSpec,
    results_dir: Path,
    robots: Sequence[str] | None = None,
    workers: int = 2,
    progress: Callable[[str], None] | None = None,
    ray: str | None = None,
) -> tuple[Mapping[str, Any], list[dict[str, Any]]]:
    """Run (or resume) the search; returns the winning record and all records in grid order.
    ``ray``: the points on Ray (:func:`planner.parallel.executor`), the same records."""
    robots = list(base.robots if robots is None else robots)
    points = grid_points(grid)
    results_dir.mkdir(parents=True, exist_ok=True)
    key = search_hash(base)  # once: the planner's files may change while the search runs
    write_atomic(
        results_dir / "grid.json",
        json.dumps({"grid": _grid_json(grid), "robots": robots, "base_hash": key}, indent=1) + "\n",
    )
    log_path = results_dir / "points.jsonl"
    done = load_done(log_path, key)
    todo = [p for p in points if point_key(p) not in done]
    if progress:
        progress(
            f"grid of {len(points)} points over {', '.join(robots)}: "
            f"{len(points) - len(todo)} done already, {len(todo)} to run on "
            + (f"{workers} process(es)" if ray is None else f"Ray ({ray})")
        )
    t0 = time.perf_counter()
    finished = [0]
    best: list[float] = [max((r["objective"] or -1.0) for r in done.values()) if done else -1.0]

    def on_done(rec: dict[str, Any]) -> None:
        with log_path.open("a") as fh:
            fh.write(json.dumps(rec, sort_keys=True) + "\n")
        finished[0] += 1
        if rec["objective"] is not None:
            best[0] = max(best[0], rec["objective"])
        if progress:
            elapsed = time.perf_counter() - t0
            eta = elapsed / finished[0] * (len(todo) - finished[0])
            ious = " ".join(
                f"{k} {'-' if v is None else f'{v:.3f}'}" for k, v in rec["iou"].items()
            )
            obj = "failed" if rec["objective"] is None else f"{rec['objective']:.4f}"
            progress(
                f"[{finished[0]}/{len(todo)}] {_short(rec['point'])} -> {obj} ({ious}; "
                f"{rec['seconds']:.0f} s) best {best[0]:.4f}, ETA {eta / 60:.1f} min"
            )

    jobs = [(p, base, robots, T_OBJECTIVE, key) for p in todo]
    run_tasks(jobs, workers, _evaluate_star, on_done, ray=ray)
    done = load_done(log_path, key)
    records = [done[point_key(p)] for p in points]
    return best_point(records), records


def _short(point: Mapping[str, Any]) -> str:
    return " ".join(f"{k.split('.')[-1]}={v}" for k, v in point.items())


def tuned_config(
    base: Config,
    winner: Mapping[str, Any],
    grid: GridSpec,
    version: str,
    robots: Sequence[str],
    n_points: int,
) -> dict[str, Any]:
    """The versioned config (a plain dict) with the winning values and their provenance."""
    config = apply_point(base, winner["point"])
    raw = config.to_dict()
    raw["version"] = version
    raw["tuned_from"] = {
        "base_version": base.version,
        "base_hash": base.hash(),
        "planner_fingerprint": planner_fingerprint(),
        "objective": f"belief's simulated IoU over the grid after {T_OBJECTIVE} demos, "
        f"mean over {', '.join(robots)}",
        "human_model_fixed": {
            "belief": dataclass_dict(base.belief),
            "human": dataclass_dict(base.human),
        },
        "grid": _grid_json(grid),
        "n_points": n_points,
        "winner": dict(winner["point"]),
        "winner_objective": winner["objective"],
        "winner_iou": dict(winner["iou"]),
    }
    from_dict(raw)  # the file must load
    return raw


def dataclass_dict(value: Any) -> dict[str, Any]:
    import dataclasses

    return dataclasses.asdict(value)


# -- command line --------------------------------------------------------------------------
CONFIGS_DIR = Path(__file__).parent / "configs"
BASE_CONFIG = CONFIGS_DIR / "default.json"  # the untuned values the search starts from
DEFAULT_OUT = CONFIGS_DIR / "tuned-v1.json"


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """The ``tune`` subcommand (registered by :mod:`planner.cli`)."""
    p = subparsers.add_parser(
        "tune",
        help="grid search of the planner's hyper-parameters (belief's IoU at T = 4)",
        description="Grid search over REMP's alpha, beta, lambda, N and task planning's "
        "a1, a2 maximising belief's simulated IoU after 4 demonstrations, averaged over "
        "the robots; the human model (gamma) stays fixed. Resumable.",
    )
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        help="base config (default: planner/configs/default.json)",
    )
    p.add_argument(
        "--grid",
        type=Path,
        default=None,
        help='JSON {"remp.alpha": [...], ...} or a list of such stages (default: built in)',
    )
    p.add_argument(
        "--results",
        type=Path,
        default=Path("var/tune"),
        help="results directory; points.jsonl there makes the search resumable",
    )
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="tuned config to write")
    p.add_argument(
        "--version",
        dest="config_version",
        default="tuned-v1",
        help="version string of the written config",
    )
    p.add_argument("--robots", default=None, help="comma-separated (default: the config's)")
    p.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    add_ray_argument(p)
    p.add_argument("--dry-run", action="store_true", help="print the grid and exit")
    p.set_defaults(func=run_tune)


def run_tune(args: argparse.Namespace) -> int:
    base = load_config(args.config if args.config is not None else BASE_CONFIG)
    grid = DEFAULT_GRID if args.grid is None else json.loads(args.grid.read_text())
    robots = None if args.robots is None else [s.strip() for s in args.robots.split(",")]
    robots = list(base.robots if robots is None else robots)
    if args.dry_run:
        print(json.dumps({"grid": grid, "n_points": len(grid_points(grid))}, indent=1))
        return 0

    def log(message: str) -> None:
        print(message, file=sys.stderr, flush=True)

    winner, records = tune(base, grid, args.results, robots, args.workers, log, ray=args.ray)
    raw = tuned_config(base, winner, grid, args.config_version, robots, len(records))
    write_atomic(args.out, json.dumps(raw, indent=2) + "\n")
    log(
        f"winner {_short(winner['point'])}: objective {winner['objective']:.4f} "
        f"({', '.join(f'{k} {v:.3f}' for k, v in winner['iou'].items())})"
    )
    log(f"wrote {args.out}")
    return 0
