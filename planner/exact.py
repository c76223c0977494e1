"""Algorithm 3 (the exact search over ordered pair sequences) against the greedy selection.

The default S x G (3 x 8 = 24 pairs) puts Algorithm 3 over its budget at T = 4
(267,744 REMP solves), so the planner runs the greedy selection. This module
runs both on a reduced S x G (default 2 starts x 5 targets: 10 pairs, 5,860 solves
for T = 1..4) with the belief cost and reports, for each T, the objective sigma
(the calibration error over the workspace grid, lower is better) and the
simulated IoU over the grid of both selections, with their pairs.

``python -m planner exact --robots A,B,C --starts 2 --targets 5 --max-demos 4 --json F``
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from planner.bundle import Progress, build_planner
from planner.config import Config, load_config
from planner.parallel import add_ray_argument, executor, uses_pool
from planner.robot import load_robot
from planner.taskplan import Demo, enumeration_size, fixed_t, greedy
from planner.traversal import iou_curve

__all__ = ["add_parser", "compare", "reduced"]


def reduced(config: Config, n_starts: int, n_targets: int) -> Config:
    """``config`` with |S| = ``n_starts`` and |G| = ``n_targets``."""
    return replace(
        config, taskplan=replace(config.taskplan, n_starts=n_starts, n_targets=n_targets)
    )


def _record(planner: Any, demos: list[Demo], sigma: float | None = None) -> dict[str, Any]:
    paths = [d.path for d in demos]
    return {
        "pairs": [list(d.pair) if d.pair is not None else None for d in demos],
        "sigma": planner.sigma(paths) if sigma is None else sigma,
        "iou": iou_curve(planner, demos)[-1],
    }


def compare(name: str, config: Config, max_demos: int, quiet: bool = True) -> dict[str, Any]:
    """Greedy and Algorithm 3 for T = 1..``max_demos`` on robot ``name`` under ``config``.

    Returns ``{"greedy": [per T], "exact": [per T], "solves", "seconds", ...}``; each
    entry has the pairs, sigma and the grid IoU after the T demos. Algorithm 3 for
    every T shares one cache of planned prefixes (a T-sequence's prefixes are the
    (T - 1)-sequences), so T = 1..max_demos costs the tree of T = max_demos. Unless
    ``quiet``, stderr hears each stage as it ends and, at least every 10 s, how many
    REMP solves the search has made of the tree's nodes.
    """
    cfg = config.for_robot(name)
    planner = build_planner(load_robot(name), cfg)
    progress = Progress(max_demos + 1, enabled=not quiet)
    t0 = time.perf_counter()
    with progress.working(f"{name}: greedy"):
        g = greedy(planner, max_demos, "belief")
    greedy_rows = [_record(planner, g[:t]) for t in range(1, max_demos + 1)]
    greedy_s = time.perf_counter() - t0
    greedy_solves = planner.solves
    progress.step(f"{name}: greedy, {greedy_solves} solves")

    t1 = time.perf_counter()
    planner.begin()
    cache: dict = {}
    exact_rows = []
    nodes = enumeration_size(len(planner.pairs), max_demos)
    at = [1]
    stop = threading.Event()

    def count() -> None:  # what the heartbeat says: the solves so far of the tree's nodes
        while not stop.wait(1.0):
            progress.doing = (
                f"{name}: Algorithm 3, T = {at[0]}, "
                f"{planner.solves - greedy_solves} of {nodes} tree nodes solved"
            )

    counter = threading.Thread(target=count, name="exact-progress", daemon=True)
    if not quiet:
        counter.start()
    try:
        with progress.working(f"{name}: Algorithm 3"):
            for t in range(1, max_demos + 1):
                at[0] = t
                demos, sigma = fixed_t(planner, t, "belief", cfg.taskplan.budget, _cache=cache)
                exact_rows.append(_record(planner, demos, sigma))
                progress.step(f"{name}: Algorithm 3, T = {t}, sigma {sigma:.1f}")
    finally:
        stop.set()
        if counter.is_alive():
            counter.join()
    return {
        "robot": name,
        "n_starts": len(planner.starts),
        "n_targets": len(planner.targets),
        "n_pairs": len(planner.pairs),
        "tree_nodes": enumeration_size(len(planner.pairs), max_demos),
        "greedy": greedy_rows,
        "exact": exact_rows,
        "greedy_solves": greedy_solves,
        "exact_solves": planner.solves - greedy_solves,
        "greedy_seconds": round(greedy_s, 1),
        "exact_seconds": round(time.perf_counter() - t1, 1),
        "failures": len(planner.failures),
    }


def _compare_star(args: tuple[str, Config, int, bool]) -> dict[str, Any]:
    return compare(*args)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """The ``exact`` subcommand (registered by :mod:`planner.cli`)."""
    p = subparsers.add_parser(
        "exact",
        help="Algorithm 3 (exact search) against greedy on a reduced S x G",
        description="Greedy and Algorithm 3 with the belief cost on |S| x |G| = starts x "
        "targets; sigma and grid IoU after each T = 1..max-demos.",
    )
    p.add_argument("--robots", default="A,B,C", help="comma-separated (default A,B,C)")
    p.add_argument("--starts", type=int, default=2, help="|S| (default 2)")
    p.add_argument("--targets", type=int, default=5, help="|G| (default 5)")
    p.add_argument("--max-demos", type=int, default=4, help="T up to (default 4)")
    p.add_argument("--config", type=Path, default=None, help="config JSON (default: tuned)")
    p.add_argument("--workers", type=int, default=None, help="processes (default: config's)")
    add_ray_argument(p)
    p.add_argument("--json", type=Path, default=None, help="results JSON file to write")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=run_exact)


def run_exact(args: argparse.Namespace) -> int:
    from planner.simulation import write_atomic

    config = reduced(load_config(args.config), args.starts, args.targets)
    robots = [r.strip() for r in args.robots.split(",") if r.strip()]
    workers = config.workers if args.workers is None else args.workers
    jobs = [(name, config, args.max_demos, args.quiet) for name in robots]
    t0 = time.perf_counter()
    if uses_pool(workers, args.ray, len(jobs)):
        with executor(workers, args.ray) as pool:
            rows = list(pool.map(_compare_star, jobs))
    else:
        rows = [compare(*job) for job in jobs]
    out = {
        "robots": {r["robot"]: r for r in rows},
        "meta": {
            "config_version": config.version,
            "n_starts": args.starts,
            "n_targets": args.targets,
            "max_demos": args.max_demos,
            "cost": "belief",
            "seconds": round(time.perf_counter() - t0, 1),
        },
    }
    text = json.dumps(out, indent=1) + "\n"
    if args.json is not None:
        write_atomic(args.json, text)
    else:
        sys.stdout.write(text)
    for r in rows:
        for t, (g, e) in enumerate(zip(r["greedy"], r["exact"], strict=True), start=1):
            print(
                f"{r['robot']} T={t}: greedy sigma {g['sigma']:.1f} IoU {g['iou']:.3f}  "
                f"exact sigma {e['sigma']:.1f} IoU {e['iou']:.3f}",
                file=sys.stderr,
            )
    return 0
