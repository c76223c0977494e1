"""Adaptive calibration in silico: ``python -m planner simulate adaptive``.

A simulated person holds a *true* belief model that may differ from the planner's
(:func:`cases`: gamma / 2, 2 gamma, another weight, and the planner's own model as the
control). Three ways of choosing the T demonstrations are shown to that same person:

- ``belief``: the pre-planned belief condition, greedy REMP-T under the planner's model
  (:mod:`planner.taskplan`), the same for everyone;
- ``adaptive``: the deployed live planner itself (:meth:`planner.live.LivePlanner.plan`,
  the function the study server's solver processes run, with its fit, its screened
  candidates, its checks and the same :class:`planner.live.LiveSettings`). Demonstration
  1 is belief's first; after each demonstration t = 1..T-1 the person answers a probe as
  they answer the estimate: the query points of {b > 0.5} of their *true* belief b after
  the demonstrations so far, each answer flipped with probability ``lapse``
  (:func:`planner.belief.estimate_with_lapses`); the live planner plans demonstration
  t + 1 from this person's probes so far. Where a plan fails, the person is shown
  belief's demonstration t + 1, as the server's fallback does. No clock limits the
  search (every screened candidate is solved): the server's time budget is the
  candidate count and this fallback, so the results depend on the seed alone;
- ``oracle``: the same live planner told the person's true model (no probes, no fit):
  the most that correcting the model can give this planner.

Measures (:func:`planner.simulation.measures_after_each`, of the person's *true* belief):
IoU over the query points (what participants are scored on) and over the grid, and the
exact expected team reward after each t, and with ``layouts`` the reward over seeded
object layouts. Belief and oracle are deterministic; adaptive is random through the
probes: one run per seed (the probes of seed s are drawn from
``numpy.random.default_rng([s, crc32(robot), crc32(case)])``), reported as the mean over
seeds with its standard error and, against belief, the per-seed difference's mean with a
95 % t interval. Every seed's result depends on the seed alone, so the output does not
depend on the number of processes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from planner import PlannerError, __version__
from planner import belief as bm
from planner.config import Config
from planner.live import (
    PREPLANNED,
    LivePlanner,
    LiveRequest,
    LiveSettings,
    PrePlanned,
    ProbeAnswers,
)
from planner.reachability import ground_truth
from planner.robot import load_robot
from planner.simulation import (
    Layouts,
    LayoutSpec,
    _context,
    mean_and_se,
    measures_after_each,
    resolve_layouts,
    run_tasks,
    write_atomic,
)
from planner.taskplan import Pair, select

__all__ = [
    "CASES",
    "DEFAULT_SEEDS",
    "FULL_SEEDS",
    "AdaptiveSpec",
    "cases",
    "markdown",
    "probe",
    "run_adaptive",
    "run_sequence",
    "simulate_adaptive",
]

CASES = ("control", "gamma/2", "2gamma", "weight=0.9")
"""The simulated person's true model: the planner's own, gamma halved and doubled, weight 0.9."""

DEFAULT_SEEDS = 8  # the reduced default run
FULL_SEEDS = 30  # --full
MEASURES = ("iou_queries", "iou", "reward")


def cases(base: bm.BeliefModel, labels: Sequence[str] = CASES) -> dict[str, bm.BeliefModel]:
    """The true models by label: ``control`` (``base``), ``gamma/2``, ``2gamma``,
    ``gamma=<value>``, ``weight=<value>``, ``d0=<value>``; the prior and kind are kept."""
    out: dict[str, bm.BeliefModel] = {}
    for label in labels:
        if label == "control":
            out[label] = base
        elif label == "gamma/2":
            out[label] = replace(base, gamma=base.gamma / 2)
        elif label == "2gamma":
            out[label] = replace(base, gamma=base.gamma * 2)
        elif "=" in label and label.split("=", 1)[0] in ("gamma", "weight", "d0"):
            name, value = label.split("=", 1)
            try:
                out[label] = replace(base, **{name: float(value)})
            except ValueError as exc:
                raise PlannerError(f"case {label!r}: {exc}") from None
        else:
            raise PlannerError(
                f"unknown case {label!r}; expected control, gamma/2, 2gamma, gamma=X, "
                "weight=X or d0=X"
            )
    return out


@dataclass(frozen=True)
class AdaptiveSpec:
    """The simulated person's answers and the live planner's settings.

    ``lapse``: the person's lapse rate (each probe answer flipped with this probability;
    the live planner does not know it and fits with its own ``live.lapse``); ``live``:
    the deployed planner's settings (default: the server's).
    """

    lapse: float = 0.05
    live: LiveSettings = LiveSettings()

    def __post_init__(self) -> None:
        if not 0.0 <= self.lapse < 0.5:
            raise PlannerError(f"lapse: expected in [0, 0.5), got {self.lapse}")


# -- one person ------------------------------------------------------------------------------
def probe(
    rng: np.random.Generator,
    human: bm.BeliefModel,
    paths: Sequence[np.ndarray],
    points: np.ndarray,
    scale: float,
    lapse: float,
) -> np.ndarray:
    """The person's marks at ``points`` after ``paths``, as they mark the estimate:
    {b > 0.5} of their belief, each flipped with probability ``lapse``; (M,) bool."""
    b = bm.belief_after(human, points, paths, scale)
    return bm.estimate_with_lapses(b, rng, lapse)


@dataclass(frozen=True)
class Shown:
    """A demonstration shown: its pair, end-effector path (K, 2), start, target and joint
    path (K, n_q)."""

    pair: Pair
    path: np.ndarray
    start_q: np.ndarray
    target: np.ndarray
    q: np.ndarray


def run_sequence(
    live: LivePlanner,
    belief: Sequence[Shown],
    n_demos: int,
    human: bm.BeliefModel,
    query_points: np.ndarray,
    spec: AdaptiveSpec,
    rng: np.random.Generator | None,
) -> dict[str, Any]:
    """One person's adaptive demonstrations (or the oracle's when ``rng`` is None).

    ``belief``: belief's pre-planned demonstrations (the first opens the sequence, and
    demonstration t replaces a plan that fails). Returns ``{"pairs", "paths", "fits":
    [fitted values after probe t, t = 1..T-1], "fit_seconds", "plans": [each plan's
    pair, sigma, candidates solved and seconds], "fallbacks": [t, reason]}``.
    """
    if len(belief) < n_demos:
        raise PlannerError(f"belief has {len(belief)} demonstrations, {n_demos} needed")
    scale = live.planner.robot.workspace_scale
    shown: list[Shown] = [belief[0]]
    probes: list[ProbeAnswers] = []
    fits: list[dict[str, float]] = []
    plans: list[dict[str, Any]] = []
    fallbacks: list[list[Any]] = []
    fit_seconds = 0.0
    for t in range(1, n_demos):
        paths = [d.path for d in shown]
        if rng is not None:
            marks = probe(rng, human, paths, query_points, scale, spec.lapse)
            probes.append(ProbeAnswers(seen=t, answers=marks))
        fallback = belief[t]
        request = LiveRequest(
            paths=paths,
            shown=[(d.start_q, d.target) for d in shown],
            points=query_points,
            probes=list(probes),
            planned=PrePlanned(fallback.path, fallback.q, fallback.start_q, fallback.target),
        )
        result = live.plan(request, spec.live, model=human if rng is None else None)
        if rng is not None:
            fit_seconds += float(result.belief.get("seconds", 0.0))
            fits.append({k: float(getattr(result.model, k)) for k in spec.live.fit})
        plans.append(
            {
                "pair": result.plan.get("pair"),
                "pre_planned": bool(result.plan.get("chose_pre_planned")),
                "sigma": result.plan.get("sigma"),
                "solved": len(result.plan["solved"]),
                "seconds": round(result.seconds, 4),
            }
        )
        d = result.demo
        if result.ok and d is not None and d.result.status == PREPLANNED:
            shown.append(fallback)
        elif result.ok and d is not None and d.pair is not None:
            shown.append(Shown(d.pair, d.path, d.start_q, d.target, d.result.q))
        else:
            fallbacks.append([t, result.reason])
            shown.append(fallback)
    return {
        "pairs": [d.pair for d in shown],
        "paths": [d.path for d in shown],
        "fits": fits,
        "fit_seconds": fit_seconds,
        "plans": plans,
        "fallbacks": fallbacks,
    }


# -- jobs (one process each) -----------------------------------------------------------------
_LIVE: dict[str, LivePlanner] = {}


def _live(
    name: str, cfg: Config, layouts: Layouts, steps: int | None = None
) -> tuple[LivePlanner, Any]:
    """This process's live planner of the robot (built once, over the simulation's planner)
    and the scene. ``steps``: the pre-planned steps (default, as the server's: the config's
    demos_per_robot; the greedy plan is incremental, so fewer steps are the same first
    steps)."""
    planner, scene = _context(name, cfg, layouts)
    steps = cfg.demos_per_robot if steps is None else steps
    key = f"{name}:{cfg.hash()}:{steps}"
    if key not in _LIVE or _LIVE[key].planner is not planner:
        _LIVE[key] = LivePlanner(planner, steps=steps)
    return _LIVE[key], scene


def _seed_rng(seed: int, robot: str, case: str) -> np.random.Generator:
    return np.random.default_rng([seed, zlib.crc32(robot.encode()), zlib.crc32(case.encode())])


def _belief_job(name: str, cfg: Config, n_demos: int, layouts: Layouts) -> dict[str, Any]:
    planner, _ = _context(name, cfg, layouts)
    demos = select(planner, n_demos, "belief", cfg.taskplan)
    return {
        "pairs": [d.pair for d in demos],
        "paths": [d.path for d in demos],
        "starts": [d.start_q for d in demos],
        "targets": [d.target for d in demos],
        "qs": [d.result.q for d in demos],
        "failures": list(planner.failures),
    }


def _sequence_job(job: tuple) -> dict[str, Any]:
    name, cfg, n_demos, layouts, case, human, seed, belief, spec = job
    t0 = time.perf_counter()
    live, scene = _live(name, cfg, layouts, n_demos)
    rng = None if seed is None else _seed_rng(seed, name, case)
    out = run_sequence(live, belief, n_demos, human, scene.query_points, spec, rng)
    m = measures_after_each(scene, human, out["paths"], cfg.human.temperature)
    m["sigma"] = _sigma(scene, human, out["paths"])
    return {
        "robot": name,
        "case": case,
        "seed": seed,
        "measures": m,
        "pairs": [list(p) for p in out["pairs"]],
        "fits": out["fits"],
        "fit_seconds": out["fit_seconds"],
        "plans": out["plans"],
        "fallbacks": out["fallbacks"],
        "seconds": time.perf_counter() - t0,
    }


def _job(job: tuple) -> dict[str, Any]:
    kind, args = job
    if kind == "belief":
        t0 = time.perf_counter()
        out = _belief_job(*args)
        return {"kind": "belief", "robot": args[0], **out, "seconds": time.perf_counter() - t0}
    return {"kind": "sequence", **_sequence_job(args)}


# -- the run ---------------------------------------------------------------------------------
def _sigma(scene: Any, human: bm.BeliefModel, paths: Sequence[np.ndarray]) -> list[float]:
    """The paper's calibration error sigma of the person's true belief after each path: the
    sum over the grid of |b(x) - f(x)| (what the greedy selection minimises)."""
    b = bm.prior(human, len(scene.grid_points))
    out = []
    for path in paths:
        b = bm.update(human, b, scene.grid_points, np.asarray(path, dtype=float), scene.scale)
        out.append(bm.calibration_error(b, scene.grid_truth))
    return out


def _series(m: Mapping[str, list]) -> dict[str, list[float]]:
    out = {k: [float(v) for v in m[k]] for k in MEASURES}
    if "sigma" in m:
        out["sigma"] = [float(v) for v in m["sigma"]]
    if "reward_by_layout" in m:
        out["reward_layouts"] = [float(np.mean(row)) for row in m["reward_by_layout"]]
    return out


def _interval(diffs: np.ndarray) -> list[float]:
    """The 95 % t interval of the mean of ``diffs`` (n >= 2; a point when n = 1)."""
    n = len(diffs)
    mean = float(np.mean(diffs))
    if n < 2:
        return [mean, mean]
    half = float(stats.t.ppf(0.975, n - 1) * np.std(diffs, ddof=1) / math.sqrt(n))
    return [mean - half, mean + half]


def simulate_adaptive(
    config: Config,
    robots: Sequence[str] | None = None,
    case_labels: Sequence[str] = CASES,
    max_demos: int = 4,
    n_seeds: int = DEFAULT_SEEDS,
    workers: int | None = None,
    spec: AdaptiveSpec | None = None,
    layouts: LayoutSpec | None = None,
    oracle: bool = True,
    progress: Callable[[str], None] | None = None,
    ray: str | None = None,
) -> dict[str, Any]:
    """Belief, adaptive (``n_seeds`` simulated people per case) and oracle, per robot and
    case; the JSON of docs/simulation.md, "Adaptive calibration in silico". ``ray``: on Ray
    (:func:`planner.parallel.executor`)."""
    spec = spec or AdaptiveSpec()
    robots = list(config.robots if robots is None else robots)
    if max_demos < 2:
        raise PlannerError(f"max_demos: adaptive needs >= 2, got {max_demos}")
    if n_seeds < 1:
        raise PlannerError(f"seeds: expected >= 1, got {n_seeds}")
    workers = config.workers if workers is None else workers
    t0 = time.perf_counter()
    configs = {name: config.for_robot(name) for name in robots}
    models = {name: cases(configs[name].belief, case_labels) for name in robots}
    drawn: dict[str, Layouts] = {}
    for name in robots:
        robot = load_robot(name)
        if robot.is_3d:
            raise PlannerError(
                f"robot {name}: adaptive calibration plans on the plane the participant's "
                "page shows; a 3D robot runs in planner simulate, not simulate adaptive"
            )
        ground_truth(robot, configs[name].ground_truth.for_robot(robot), workers, ray=ray)
        drawn[name] = resolve_layouts(load_robot(name), configs[name], layouts, progress)

    def log(message: str) -> None:
        if progress:
            progress(f"[{time.perf_counter() - t0:6.0f} s] {message}")

    # belief first: its first demonstration opens every adaptive sequence
    belief_jobs = [("belief", (name, configs[name], max_demos, drawn[name])) for name in robots]
    belief = {
        r["robot"]: r
        for r in run_tasks(
            belief_jobs,
            workers,
            _job,
            lambda r: log(f"belief {r['robot']} planned ({r['seconds']:.1f} s)"),
            ray=ray,
        )
    }
    jobs = []
    for name in robots:
        got = belief[name]
        shown = [
            Shown(tuple(pair), np.asarray(path), np.asarray(start), np.asarray(target), q)
            for pair, path, start, target, q in zip(
                got["pairs"], got["paths"], got["starts"], got["targets"], got["qs"], strict=True
            )
        ]
        for case, human in models[name].items():
            seeds: list[int | None] = list(range(n_seeds))
            if oracle:
                seeds.append(None)
            for seed in seeds:
                job = (name, configs[name], max_demos, drawn[name], case, human, seed, shown, spec)
                jobs.append(("sequence", job))
    done = [0]

    def on_done(r: dict[str, Any]) -> None:
        done[0] += 1
        who = "oracle" if r["seed"] is None else f"seed {r['seed']}"
        fitted = ""
        if r["fits"]:
            fitted = ", fitted " + ", ".join(f"{k} {v:.3g}" for k, v in r["fits"][-1].items())
        fell = f", {len(r['fallbacks'])} fallback(s)" if r["fallbacks"] else ""
        log(
            f"[{done[0]}/{len(jobs)}] {r['robot']} {r['case']} {who}: query IoU@T "
            f"{r['measures']['iou_queries'][-1]:.3f}, grid IoU@T "
            f"{r['measures']['iou'][-1]:.3f} ({r['seconds']:.1f} s{fitted}{fell})"
        )

    results = run_tasks(jobs, workers, _job, on_done, ray=ray)

    out: dict[str, Any] = {"robots": {}}
    for name in robots:
        scene_ctx = _context(name, configs[name], drawn[name])[1]
        temperature = configs[name].human.temperature
        entry: dict[str, Any] = {}
        for case, human in models[name].items():
            own_paths = belief[name]["paths"]
            m = measures_after_each(scene_ctx, human, own_paths, temperature)
            b = _series(m | {"sigma": _sigma(scene_ctx, human, own_paths)})
            mine = [r for r in results if r["robot"] == name and r["case"] == case]
            runs = sorted((r for r in mine if r["seed"] is not None), key=lambda r: r["seed"])
            rec: dict[str, Any] = {
                "human_belief": dataclasses.asdict(human) | {"kind": human.KIND},
                "belief": b | {"pairs": [list(p) for p in belief[name]["pairs"]]},
            }
            per_seed = [_series(r["measures"]) for r in runs]
            adaptive: dict[str, Any] = {"n_seeds": len(runs)}
            difference: dict[str, Any] = {}
            for key in b:
                samples = np.array([s[key] for s in per_seed])  # (n_seeds, T)
                mean, se = mean_and_se(samples.tolist())
                adaptive[key], adaptive[f"{key}_se"] = mean, se
                diffs = samples - np.asarray(b[key])[None, :]
                difference[key] = {
                    "mean": [float(v) for v in diffs.mean(axis=0)],
                    "ci95": [_interval(diffs[:, t]) for t in range(max_demos)],
                    "wins": [int(np.sum(diffs[:, t] > 1e-9)) for t in range(max_demos)],
                    "losses": [int(np.sum(diffs[:, t] < -1e-9)) for t in range(max_demos)],
                }
            fitted: dict[str, Any] = {}
            for k in spec.live.fit:
                values = np.array([[f[k] for f in r["fits"]] for r in runs])  # (n_seeds, T-1)
                fitted[k] = {
                    "planner": float(getattr(configs[name].belief, k)),
                    "truth": float(getattr(human, k)),
                    "median": [float(v) for v in np.median(values, axis=0)],
                    "geometric_mean" if k in ("gamma", "d0") else "mean": [
                        float(v)
                        for v in (
                            np.exp(np.log(values).mean(axis=0))
                            if k in ("gamma", "d0")
                            else values.mean(axis=0)
                        )
                    ],
                    "per_seed": values.tolist(),
                }
            adaptive["fitted"] = fitted
            adaptive["per_seed"] = [
                s
                | {
                    "seed": r["seed"],
                    "pairs": r["pairs"],
                    "fits": r["fits"],
                    "plans": r["plans"],
                    "fallbacks": r["fallbacks"],
                }
                for s, r in zip(per_seed, runs, strict=True)
            ]
            adaptive["fit_seconds_mean"] = float(np.mean([r["fit_seconds"] for r in runs]))
            adaptive["plan_seconds_max"] = max(p["seconds"] for r in runs for p in r["plans"])
            adaptive["fallbacks"] = sum(len(r["fallbacks"]) for r in runs)
            rec["adaptive"] = adaptive
            rec["difference"] = difference
            orc = [r for r in mine if r["seed"] is None]
            if orc:
                rec["oracle"] = _series(orc[0]["measures"]) | {
                    "pairs": orc[0]["pairs"],
                    "fallbacks": len(orc[0]["fallbacks"]),
                }
            entry[case] = rec
        out["robots"][name] = entry
    out["meta"] = {
        "planner_version": __version__,
        "config_version": config.version,
        "config_hash": config.hash(),
        "max_demos": max_demos,
        "n_seeds": n_seeds,
        "cases": list(case_labels),
        "fit": list(spec.live.fit),
        "live": spec.live.to_dict(),
        "probes": "threshold: {b > 0.5} of the true belief, each answer flipped with the lapse",
        "lapse": spec.lapse,
        "oracle": oracle,
        "planner_belief": {
            n: dataclasses.asdict(configs[n].belief) | {"kind": configs[n].belief.KIND}
            for n in robots
        },
        "s_x_g": {n: [configs[n].taskplan.n_starts, configs[n].taskplan.n_targets] for n in robots},
        "temperature": {n: configs[n].human.temperature for n in robots},
        "layouts": None
        if layouts is None or layouts.n == 0
        else {"n": layouts.n, "seed": layouts.seed, "min_distance_m": layouts.min_distance},
        "interval": "95 % t interval over seeds of adaptive minus belief (paired: one person)",
        "seconds": round(time.perf_counter() - t0, 1),
    }
    return out


# -- tables and figures ----------------------------------------------------------------------
def _fmt_ci(ci: Sequence[float], digits: int) -> str:
    return f"[{ci[0]:+.{digits}f}, {ci[1]:+.{digits}f}]"


def verdict(ci: Sequence[float], lower_is_better: bool = False) -> str:
    """Better or worse when the 95 % interval of adaptive - belief excludes 0, else a tie;
    ``lower_is_better`` for sigma."""
    if ci[0] <= 0 <= ci[1]:
        return "tie"
    return "better" if (ci[0] > 0) != lower_is_better else "**worse**"


def markdown(results: Mapping[str, Any]) -> str:
    """At T: per robot and case, belief, adaptive (mean ± SE), oracle, the difference with
    its 95 % interval and verdict, for IoU over the query points (the headline: what
    participants are scored on), IoU over the grid, reward and sigma; then the fitted
    parameters. A robot in ``meta.previous_by_robot`` (entries kept from an earlier run)
    is marked with an asterisk, and a note above the tables says what it is."""
    T = results["meta"]["max_demos"]
    previous: Mapping[str, str] = results["meta"].get("previous_by_robot") or {}
    label = {robot: f"{robot}*" if robot in previous else robot for robot in results["robots"]}
    keys = [("iou_queries", 3), ("iou", 3), ("reward", 2), ("sigma", 0)]
    first = next(iter(next(iter(results["robots"].values())).values()))
    if "reward_layouts" in first["belief"]:
        keys.append(("reward_layouts", 2))
    lines = []
    for robot, what in previous.items():
        lines += [f"\\* Robot {robot}: {what}", ""]
    for key, digits in keys:
        if key not in first["belief"]:
            continue
        note = " (lower is better)" if key == "sigma" else ""
        lines.append(f"**{key} at T = {T}{note}**")
        lines.append("")
        lines.append(
            "| robot | case | belief | adaptive | oracle | adaptive - belief (95 % CI) | "
            "verdict | seeds above / below belief |"
        )
        lines.append("|---|---|---:|---:|---:|---:|:---:|---:|")
        for robot, entry in results["robots"].items():
            for case, rec in entry.items():
                a, d = rec["adaptive"], rec["difference"][key]
                oracle = rec.get("oracle", {}).get(key)
                lines.append(
                    f"| {label[robot]} | {case} | {rec['belief'][key][-1]:.{digits}f} | "
                    f"{a[key][-1]:.{digits}f} ± {a[key + '_se'][-1]:.{digits}f} | "
                    f"{'' if oracle is None else f'{oracle[-1]:.{digits}f}'} | "
                    f"{d['mean'][-1]:+.{digits}f} {_fmt_ci(d['ci95'][-1], digits)} | "
                    f"{verdict(d['ci95'][-1], key == 'sigma')} | "
                    f"{d['wins'][-1]} / {d['losses'][-1]} |"
                )
        lines.append("")
    fit_keys = results["meta"]["fit"]
    lines.append("**fitted parameters (median over seeds) after probe t = 1..T-1**")
    lines.append("")
    lines.append(
        "| robot | case | parameter | planner | truth | "
        + " | ".join(f"t={t}" for t in range(1, T))
        + " |"
    )
    lines.append("|---|---|---|---:|---:|" + "---:|" * (T - 1))
    for robot, entry in results["robots"].items():
        for case, rec in entry.items():
            for k in fit_keys:
                if k not in rec["adaptive"]["fitted"]:
                    continue
                f = rec["adaptive"]["fitted"][k]
                lines.append(
                    f"| {label[robot]} | {case} | {k} | {f['planner']:.3g} | {f['truth']:.3g} | "
                    + " | ".join(f"{v:.3g}" for v in f["median"])
                    + " |"
                )
    return "\n".join(lines)


_STYLE = {
    "belief": {"color": "#1f77b4", "marker": "o", "label": "belief (pre-planned)"},
    "adaptive": {"color": "#d62728", "marker": "D", "label": "adaptive (the live planner)"},
    "oracle": {
        "color": "#7f7f7f",
        "marker": "x",
        "linestyle": "--",
        "label": "oracle (true model)",
    },
}
_YLABEL = {
    "iou": "IoU (workspace grid)",
    "iou_queries": "IoU (query points)",
    "reward": "Expected reward",
    "reward_layouts": "Reward over layouts",
    "sigma": "Calibration error sigma",
}


def plot_adaptive(
    results: Mapping[str, Any], out_dir: str | Path, stem: str = "adaptive"
) -> list[Path]:
    """``{stem}_{measure}.png/.svg`` (rows: cases, columns: robots; adaptive's SE as a band)
    and ``{stem}_fitted_{parameter}.png/.svg`` (the fitted parameters' median and quartiles
    against t). A robot in ``meta.previous_by_robot`` is titled as the previous
    simulation's."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    robots = list(results["robots"])
    case_labels = list(results["robots"][robots[0]])
    T = results["meta"]["max_demos"]
    xs = list(range(1, T + 1))
    written: list[Path] = []
    previous = results["meta"].get("previous_by_robot") or {}
    title = {
        r: f"Robot {r} (previous simulation)" if r in previous else f"Robot {r}" for r in robots
    }
    measures = [k for k in _YLABEL if k in results["robots"][robots[0]][case_labels[0]]["belief"]]

    def save(fig: Any, name: str) -> None:
        fig.tight_layout()
        for ext in ("png", "svg"):
            path = out / f"{stem}_{name}.{ext}"
            fig.savefig(path, dpi=130 if ext == "png" else None)
            written.append(path)
        plt.close(fig)

    for measure in measures:
        fig, axes = plt.subplots(
            len(case_labels),
            len(robots),
            figsize=(3.6 * len(robots), 2.6 * len(case_labels)),
            squeeze=False,
            sharex=True,
            sharey=True,
        )
        for i, case in enumerate(case_labels):
            for j, robot in enumerate(robots):
                ax, rec = axes[i][j], results["robots"][robot][case]
                for method in ("belief", "oracle", "adaptive"):
                    if method not in rec:
                        continue
                    values = rec[method][measure]
                    ax.plot(xs, values, linewidth=1.6, markersize=4, **_STYLE[method])
                    se = rec[method].get(f"{measure}_se")
                    if se:
                        lo = [v - s for v, s in zip(values, se, strict=True)]
                        hi = [v + s for v, s in zip(values, se, strict=True)]
                        ax.fill_between(xs, lo, hi, color=_STYLE[method]["color"], alpha=0.2)
                ax.grid(True, alpha=0.3)
                ax.set_xticks(xs)
                if i == 0:
                    ax.set_title(title[robot], fontsize=11)
                if j == 0:
                    ax.set_ylabel(f"{case}\n{_YLABEL[measure]}", fontsize=9)
                if i == len(case_labels) - 1:
                    ax.set_xlabel("Number of demonstrations", fontsize=10)
                if measure.startswith("iou"):
                    ax.set_ylim(0.0, 1.0)
        axes[0][-1].legend(loc="lower right", fontsize=8)
        save(fig, measure)

    for k in results["meta"]["fit"]:
        fig, axes = plt.subplots(
            1, len(robots), figsize=(3.8 * len(robots), 3.2), squeeze=False, sharey=True
        )
        colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
        for j, robot in enumerate(robots):
            ax = axes[0][j]
            for c, case in enumerate(case_labels):
                f = results["robots"][robot][case]["adaptive"]["fitted"][k]
                values = np.asarray(f["per_seed"], dtype=float)
                ts = list(range(1, T))
                color = colors[c % len(colors)]
                ax.plot(ts, f["median"], marker="o", color=color, label=f"{case} (median)")
                ax.fill_between(
                    ts,
                    np.percentile(values, 25, axis=0),
                    np.percentile(values, 75, axis=0),
                    color=color,
                    alpha=0.15,
                )
                ax.axhline(f["truth"], color=color, linestyle=":", linewidth=1.2)
            ax.axhline(f["planner"], color="black", linestyle="--", linewidth=1, label="planner's")
            if k in ("gamma", "d0"):
                ax.set_yscale("log")
            ax.set_title(title[robot], fontsize=11)
            ax.set_xlabel("Probes answered (t)", fontsize=10)
            ax.set_xticks(list(range(1, T)))
            ax.grid(True, alpha=0.3)
        axes[0][0].set_ylabel(f"fitted {k} (dotted: the truth)", fontsize=10)
        axes[0][-1].legend(fontsize=7, loc="best")
        save(fig, f"fitted_{k}")
    return written


# -- command line (the ``adaptive`` mode of ``simulate``) -------------------------------------
def command_line(args: argparse.Namespace) -> str:
    """The canonical command of a ``simulate adaptive`` run (printed and stored in meta)."""
    parts = ["python -m planner simulate adaptive"]
    if args.robots:
        parts.append(f"--robots {args.robots}")
    parts.append(f"--cases {args.cases}")
    parts.append(f"--max-demos {args.max_demos}")
    parts.append(f"--seeds {args.seeds}")
    if args.fit is not None:
        parts.append(f"--fit {args.fit}")
    if args.candidates is not None:
        parts.append(f"--candidates {args.candidates}")
    if args.response is not None:
        parts.append(f"--response {args.response}")
    if args.prior_sd is not None:
        parts.append(f"--prior-sd {args.prior_sd:g}")
    if args.no_preplanned:
        parts.append("--no-preplanned")
    parts.append(f"--lapse {args.lapse:g}")
    if args.layouts:
        parts.append(f"--layouts {args.layouts}")
    if args.no_oracle:
        parts.append("--no-oracle")
    if args.config is not None:
        parts.append(f"--config {args.config}")
    for flag, value in (("--json", args.json), ("--markdown", args.markdown)):
        if value is not None:
            parts.append(f"{flag} {value}")
    if args.plot is not None:
        parts.append(f"--plot {args.plot}")
        if args.plot_stem != "simulation":
            parts.append(f"--plot-stem {args.plot_stem}")
    return " ".join(parts)


def run_adaptive(args: argparse.Namespace) -> int:
    """``simulate adaptive`` (the parser is :func:`planner.simulation.add_parser`'s)."""
    from planner.config import load_config

    config = load_config(args.config)
    log = None if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    if args.seeds is None:
        args.seeds = FULL_SEEDS if args.full else DEFAULT_SEEDS
    if args.max_demos is None:
        args.max_demos = config.demos_per_robot
    if args.cases is None:
        args.cases = ",".join(CASES)
    live: dict[str, Any] = {}  # the live planner's own settings, unless overridden
    if args.fit is not None:
        live["fit"] = tuple(s.strip() for s in args.fit.split(",") if s.strip())
    if args.candidates is not None:
        live["candidates"] = args.candidates
    if args.response is not None:
        live["response"] = args.response
    if args.prior_sd is not None:
        live["prior_sd"] = args.prior_sd
    if args.no_preplanned:
        live["preplanned"] = False
    spec = AdaptiveSpec(lapse=args.lapse, live=replace(LiveSettings(), **live))
    command = command_line(args)
    if log:
        log(f"command: {command}")
    results = simulate_adaptive(
        config,
        robots=None if not args.robots else [s.strip() for s in args.robots.split(",")],
        case_labels=[s.strip() for s in args.cases.split(",") if s.strip()],
        max_demos=args.max_demos,
        n_seeds=args.seeds,
        workers=args.workers,
        spec=spec,
        layouts=LayoutSpec(args.layouts, args.layout_seed, args.layout_distance),
        oracle=not args.no_oracle,
        progress=log,
        ray=args.ray,
    )
    results["meta"]["command"] = command
    text = json.dumps(results, indent=1) + "\n"
    if args.json is not None:
        write_atomic(args.json, text)
        if log:
            log(f"wrote {args.json} ({results['meta']['seconds']} s)")
    else:
        sys.stdout.write(text)
    if args.markdown is not None:
        write_atomic(args.markdown, markdown(results) + "\n")
        if log:
            log(f"wrote {args.markdown}")
    if args.plot is not None:
        stem = "adaptive" if args.plot_stem == "simulation" else args.plot_stem
        for path in plot_adaptive(results, args.plot, stem=stem):
            if log:
                log(f"wrote {path}")
    if log:
        log(f"figures and tables from: {command}")
    return 0
