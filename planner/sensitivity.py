"""Sensitivity of the simulated ordering to the belief model.

For each setting of the belief model (the mixture's weight and d0, and the
noisy-OR alternative, :mod:`planner.belief`), in two modes:

- ``human``: only the simulated participant holds the setting; the planner plans
  with the config's model (how much the ordering depends on the planner knowing
  the human's model);
- ``both``: the planner plans with the setting too (``config.belief`` replaced).

Belief (greedy REMP-T), static (belief's pairs, static cost) and traversal
(``n_seeds`` draws) are planned for ``max_demos`` demonstrations; the IoU over the
grid and the exact expected reward after the last one (T = 4 by default) are
reported, with the verdict whether belief > traversal > static holds for each.
Traversal and static never read the belief model beyond the uniform prior, so
traversal is planned once and static follows belief's pairs in each mode.

``python -m planner sensitivity --robots A,B,C --seeds 100 --json FILE``
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from planner import __version__
from planner import belief as bm
from planner.config import Config, load_config
from planner.parallel import add_ray_argument
from planner.robot import load_robot
from planner.simulation import (
    TRAVERSAL_CHUNK,
    LayoutSpec,
    _context,
    mean_and_se,
    measures_after_each,
    planned_paths,
    resolve_layouts,
    run_tasks,
    write_atomic,
)
from planner.traversal import traversal_demos

__all__ = ["SETTINGS", "add_parser", "sensitivity", "settings", "verdicts"]


def settings(base: bm.BeliefModel) -> dict[str, bm.BeliefModel]:
    """The settings, by label: the base model, weight, d0 at half and double, noisy-OR."""
    out: dict[str, bm.BeliefModel] = {"base": base}
    for w in (0.25, 0.5, 0.75, 0.9):
        if w != base.weight:
            out[f"weight={w}"] = replace(base, weight=w)
    out[f"d0={base.d0 / 2:g}"] = replace(base, d0=base.d0 / 2)
    out[f"d0={base.d0 * 2:g}"] = replace(base, d0=base.d0 * 2)
    out["noisy_or"] = bm.NoisyOrModel(gamma=base.gamma, d0=base.d0, weight=base.weight)
    return out


SETTINGS = tuple(settings(bm.BeliefModel()))


def _plan_job(args: tuple[str, Config, int, str, bm.BeliefModel]) -> dict[str, Any]:
    """Belief and static planned with ``model`` (the planner of ``cfg``, its model swapped)."""
    name, cfg, max_demos, label, model = args
    t0 = time.perf_counter()
    planner, _ = _context(name, cfg)
    own = planner.model
    planner.model = model  # the static solutions it caches depend on the prior alone
    try:
        plans = planned_paths(planner, ("belief", "static"), max_demos, cfg)
    finally:
        planner.model = own
    return {
        "robot": name,
        "label": label,
        "paths": {m: p[-1] for m, p in plans.items()},
        "failures": len(planner.failures),
        "seconds": time.perf_counter() - t0,
    }


def _traversal_job(args: tuple[str, Config, int, tuple[int, ...]]) -> dict[str, Any]:
    name, cfg, max_demos, seeds = args
    t0 = time.perf_counter()
    planner, _ = _context(name, cfg)
    margin = cfg.taskplan.target_margin
    paths = [
        [d.path for d in traversal_demos(planner, max_demos, s, cfg.traversal, margin)]
        for s in seeds
    ]
    return {
        "robot": name,
        "label": "traversal",
        "paths": paths,
        "seconds": time.perf_counter() - t0,
    }


def _measure(scene: Any, model: bm.BeliefModel, paths: Sequence, temperature: float) -> dict:
    m = measures_after_each(scene, model, paths, temperature, last_only=True)
    out = {"iou": m["iou"][-1], "reward": m["reward"][-1]}
    if "reward_by_layout" in m:
        out["reward_layouts"] = float(np.mean(m["reward_by_layout"][-1]))
    return out


def verdicts(row: dict[str, Any]) -> dict[str, bool]:
    """belief > traversal > static (and its halves) on IoU and reward of one row."""
    out = {}
    for key in ("iou", "reward", "reward_layouts"):
        if key not in row["belief"]:
            continue
        b, s, t = row["belief"][key], row["static"][key], row["traversal"][key]
        out[f"{key}_belief>static"] = b > s
        out[f"{key}_belief>traversal"] = b > t
        out[f"{key}_traversal>static"] = t > s
        out[f"{key}_order"] = b > t > s
    return out


def sensitivity(
    config: Config,
    robots: Sequence[str],
    max_demos: int = 4,
    n_seeds: int = 100,
    workers: int = 2,
    layouts: LayoutSpec | None = None,
    progress: Any = None,
    ray: str | None = None,
) -> dict[str, Any]:
    """Rows ``{mode, setting, robot, belief, static, traversal, verdicts}`` (see module);
    ``ray``: the jobs on Ray (:func:`planner.parallel.executor`), the same rows."""
    t0 = time.perf_counter()
    cfgs = {name: config.for_robot(name) for name in robots}
    models = {name: settings(cfgs[name].belief) for name in robots}
    jobs: list[tuple] = []
    for name in robots:
        for label, model in models[name].items():
            if model.prior != cfgs[name].belief.prior:
                raise ValueError("sensitivity settings keep the prior (static's cost)")
            jobs.append(("plan", (name, cfgs[name], max_demos, label, model)))
        for i in range(0, n_seeds, TRAVERSAL_CHUNK):
            seeds = tuple(range(i, min(i + TRAVERSAL_CHUNK, n_seeds)))
            jobs.append(("traversal", (name, cfgs[name], max_demos, seeds)))

    done = [0]

    def on_done(out: dict[str, Any]) -> None:
        done[0] += 1
        if progress:
            progress(
                f"[{done[0]}/{len(jobs)}] {out['robot']} {out['label']} ({out['seconds']:.1f} s)"
            )

    results = run_tasks(jobs, workers, _run_job, on_done, ray=ray)
    rows = []
    for name in robots:
        cfg = cfgs[name]
        _, scene = _context(name, cfg, resolve_layouts(load_robot(name), cfg, layouts))
        temp = cfg.human.temperature
        plans = {r["label"]: r["paths"] for r in results if r["robot"] == name}
        trav_paths = [
            p
            for r in results
            if r["robot"] == name and r["label"] == "traversal"
            for p in r["paths"]
        ]
        for label, model in models[name].items():
            trav = [_measure(scene, model, p, temp) for p in trav_paths]
            trav_mean = {k: float(np.mean([t[k] for t in trav])) for k in trav[0]}
            trav_se = {f"{k}_se": mean_and_se([[t[k]] for t in trav])[1][0] for k in trav[0]}
            for mode, planned in (("human", plans["base"]), ("both", plans[label])):
                if mode == "both" and label == "base":
                    continue
                row = {
                    "mode": mode if label != "base" else "base",
                    "setting": label,
                    "robot": name,
                    "human_belief": dataclasses.asdict(model) | {"kind": model.KIND},
                    "belief": _measure(scene, model, planned["belief"], temp),
                    "static": _measure(scene, model, planned["static"], temp),
                    "traversal": trav_mean | trav_se,
                }
                row["verdicts"] = verdicts(row)
                rows.append(row)
    return {
        "rows": rows,
        "meta": {
            "planner_version": __version__,
            "config_version": config.version,
            "config_hash": config.hash(),
            "T": max_demos,
            "traversal_seeds": n_seeds,
            "layouts": None if layouts is None or layouts.n == 0 else dataclasses.asdict(layouts),
            "seconds": round(time.perf_counter() - t0, 1),
        },
    }


def _run_job(job: tuple) -> dict[str, Any]:
    kind, args = job
    return _plan_job(args) if kind == "plan" else _traversal_job(args)


def markdown(results: dict[str, Any]) -> str:
    """One table row per (mode, setting, robot): IoU and reward of the three, and verdicts."""
    head = (
        "| mode | setting | robot | belief IoU | static IoU | traversal IoU | IoU order | "
        "belief reward | static reward | traversal reward | reward order |"
    )
    has_layouts = any("reward_layouts" in r["belief"] for r in results["rows"])
    if has_layouts:
        head += " layouts: belief / static / traversal | layouts order |"
    rule = "|" + "---|" * 3 + "---:|" * 3 + ":---:|" + "---:|" * 3 + ":---:|"
    if has_layouts:
        rule += "---:|:---:|"
    lines = [head, rule]
    yes = {True: "yes", False: "**no**"}
    for r in results["rows"]:
        v = r["verdicts"]
        b, s, t = r["belief"], r["static"], r["traversal"]
        line = (
            f"| {r['mode']} | {r['setting']} | {r['robot']} | {b['iou']:.3f} | {s['iou']:.3f} | "
            f"{t['iou']:.3f} | {yes[v['iou_order']]} | {b['reward']:.2f} | {s['reward']:.2f} | "
            f"{t['reward']:.2f} | {yes[v['reward_order']]} |"
        )
        if has_layouts:
            line += (
                f" {b['reward_layouts']:.2f} / {s['reward_layouts']:.2f} / "
                f"{t['reward_layouts']:.2f} | {yes[v['reward_layouts_order']]} |"
            )
        lines.append(line)
    return "\n".join(lines)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """The ``sensitivity`` subcommand (registered by :mod:`planner.cli`)."""
    p = subparsers.add_parser(
        "sensitivity",
        help="belief-model sensitivity of the simulated ordering",
        description="IoU and reward after max-demos demonstrations of belief, static and "
        "traversal for each belief-model setting (weight 0.25/0.5/0.75/0.9, d0 halved "
        "and doubled, noisy-OR), held by the simulated human only and by both.",
    )
    p.add_argument("--robots", default="A,B,C", help="comma-separated (default A,B,C)")
    p.add_argument("--max-demos", type=int, default=4, help="T (default 4)")
    p.add_argument("--seeds", type=int, default=100, help="traversal seeds (default 100)")
    p.add_argument("--config", type=Path, default=None, help="config JSON (default: tuned)")
    p.add_argument("--workers", type=int, default=None, help="processes (default: config's)")
    add_ray_argument(p)
    p.add_argument("--layouts", type=int, default=0, help="also the reward over N layouts")
    p.add_argument("--layout-distance", type=float, default=0.05, help="m (default 0.05)")
    p.add_argument("--json", type=Path, default=None, help="results JSON file to write")
    p.add_argument("--markdown", type=Path, default=None, help="table (Markdown) to write")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=run_sensitivity)


def run_sensitivity(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    log = None if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    results = sensitivity(
        config,
        [r.strip() for r in args.robots.split(",") if r.strip()],
        max_demos=args.max_demos,
        n_seeds=args.seeds,
        workers=config.workers if args.workers is None else args.workers,
        layouts=LayoutSpec(args.layouts, 0, args.layout_distance),
        progress=log,
        ray=args.ray,
    )
    text = json.dumps(results, indent=1) + "\n"
    if args.json is not None:
        write_atomic(args.json, text)
    else:
        sys.stdout.write(text)
    if args.markdown is not None:
        write_atomic(args.markdown, markdown(results) + "\n")
    return 0
