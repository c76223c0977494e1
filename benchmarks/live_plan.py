"""Measured cost of one live plan of the adaptive condition, per robot, in one process.

    python benchmarks/live_plan.py [--stimuli var/stimuli.json] [--robots A,B,C]
                                   [--participants 20] [--candidates 3]
                                   [--interpreted | --both]

For each robot, builds the live planner from the bundle's own hyperparameters (as the
server's solver processes do: with its pre-planned candidates), then plans
demonstrations 2..T for ``--participants`` simulated probers with the live planner's own
settings (planner.live.LiveSettings). Prober k shows the bundle's belief demonstrations,
and answers each probe with the ground truth at the query points, each answer flipped
with probability 0.1 * (k mod 4). Each job has the bundle's belief demonstration of its
step as its fallback candidate, and no deadline (a budget of an hour). Prints per robot:
- the wall time of a plan: median, p95 and max;
- its CPU time, median;
- the share of that time spent in REMP's solves;
- the REMP solves themselves (each a belief-cost solve warm-started from its pair's
  pre-planned trajectory): count, median and p95;
- how many plans chose a pre-planned trajectory (no solve of theirs won);
- how many plans failed;
- which NLPs ran over compiled functions (planner.compiled, found in the cache as the
  server's processes find them; ``--interpreted``: none).

``--both`` plans every job over CasADi's own evaluation and over the compiled functions,
one right after the other (alternating which goes first), so the two rows per robot are
measured in the same run under the same load, and says how many jobs gave the same plan.

These are the figures that bound how many adaptive participants a machine's solver
processes can serve. A plan's CPU time times the plans per second is the load the pool
carries. Other work on the same cores inflates them; the machine's load average is
printed beside.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.services.adaptive import live_planner  # noqa: E402
from planner.config import from_dict  # noqa: E402
from planner.live import LiveSettings  # noqa: E402
from planner.reachability import cache_dir  # noqa: E402


def jobs_for(robot: str, data: dict, config: dict, n: int, candidates: int) -> list[dict]:
    demos = data["conditions"]["belief"]["demos"]
    points = [[p["x"], p["y"]] for p in data["query_points"]]
    truth = np.array([bool(p["reachable"]) for p in data["query_points"]])
    out = []
    for k in range(n):
        rng = np.random.default_rng(k)
        flip = 0.1 * (k % 4)
        probes = []
        for t in range(1, len(demos)):
            answers = truth ^ (rng.random(len(truth)) < flip)
            probes.append({"seen": t, "answers": answers.tolist()})
            planned = demos[t]
            out.append(
                {
                    "robot": robot,
                    "config": config,
                    "paths": [d["ee"] for d in demos[:t]],
                    "shown": [(d["start_q"], d["target"]) for d in demos[:t]],
                    "points": points,
                    "probes": list(probes),
                    "planned": {k: planned[k] for k in ("ee", "q", "start_q", "target")},
                    "settings": {**LiveSettings().to_dict(), "candidates": candidates},
                    "deadline": time.time() + 3600.0,
                }
            )
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stimuli", type=Path, default=ROOT / "var" / "stimuli.json")
    parser.add_argument("--robots", help="comma-separated robot names (default: the bundle's)")
    parser.add_argument("--participants", type=int, default=20)
    parser.add_argument(
        "--candidates",
        type=int,
        default=LiveSettings().candidates,
        help="CALIB_ADAPTIVE_CANDIDATES (default: the live planner's)",
    )
    parser.add_argument(
        "--interpreted",
        action="store_true",
        help="solve over CasADi's own evaluation of the NLP, not the cached compiled functions",
    )
    parser.add_argument(
        "--both",
        action="store_true",
        help="plan every job both ways in the same run (compiling first if needed): two rows",
    )
    args = parser.parse_args()
    print(f"command: python benchmarks/live_plan.py {shlex.join(sys.argv[1:])}".strip())
    if not args.stimuli.exists():
        print(f"no stimulus bundle at {args.stimuli}: run `make stimuli` first", file=sys.stderr)
        return 2
    bundle = json.loads(args.stimuli.read_text())
    base = from_dict(bundle["hyperparameters"])
    robots = args.robots.split(",") if args.robots else list(bundle["robots"])
    print(f"bundle planner version {bundle['planner_version']}")
    print(f"machine: {os.cpu_count()} cores, load average before: {os.getloadavg()}")
    print(
        "robot  plans  wall med    p95    max  cpu med  solves     n    med    p95  failed  pre-pl."
        "  warm-up  compiled"
    )
    for robot in robots:
        config = base.for_robot(robot).to_dict()
        warm = live_planner.warm(robot, config)
        remp = live_planner.planner_for(robot, config)[0].planner.remp
        if args.both:
            remp.compile(cache_dir())  # where the cache has no library yet
            modes = ["interpreted", "compiled"]
        else:
            if args.interpreted:
                remp.unload_compiled()
            modes = ["as found"]
        rows = {
            m: {"walls": [], "cpus": [], "solver": [], "solves": [], "failed": 0, "pre": 0}
            for m in modes
        }
        same = 0
        jobs = jobs_for(robot, bundle["robots"][robot], config, args.participants, args.candidates)
        for i, job in enumerate(jobs):
            plans = {}
            # Both ways one job after the other, which goes first alternating (a distance
            # cache warmed by the first helps the second).
            for mode in modes if i % 2 == 0 else modes[::-1]:
                if mode == "interpreted":
                    remp.unload_compiled()
                elif mode == "compiled":
                    remp.load_compiled(cache_dir())
                row = rows[mode]
                t0, c0 = time.perf_counter(), time.process_time()
                result = live_planner.plan(job)
                row["walls"].append(time.perf_counter() - t0)
                row["cpus"].append(time.process_time() - c0)
                row["solver"].append(float(result.get("solver_seconds") or 0.0))
                row["solves"] += [c["seconds"] for c in result["plan"]["solved"] if "seconds" in c]
                row["failed"] += not result["ok"]
                row["pre"] += bool(result["plan"].get("chose_pre_planned"))
                row["compiled"] = ",".join(result["plan"]["compiled"]) or "none"
                plans[mode] = (result["ok"], result.get("demo", {}).get("q"))
            same += len(set(map(repr, plans.values()))) == 1
        for mode in modes:
            row = rows[mode]
            wall, solve = 1000 * np.array(row["walls"]), 1000 * np.array(row["solves"])
            share = sum(row["solver"]) / sum(row["walls"])
            print(
                f"{robot:5s} {len(wall):6d} {np.median(wall):8.1f} {np.percentile(wall, 95):6.1f} "
                f"{wall.max():6.1f} {1000 * np.median(row['cpus']):8.1f} {100 * share:6.0f}% "
                f"{len(solve):5d} {np.median(solve):6.1f} {np.percentile(solve, 95):6.1f} "
                f"{row['failed']:7d} {row['pre']:8d} {warm:7.1f} s  {row['compiled']}"
            )
        if args.both:
            print(f"      the same plan both ways (pair and joint path): {same} of {len(jobs)}")
    print(
        "(ms; 'solves': the share of the wall time in REMP's solves; 'n', 'med', 'p95': the"
        " plans' REMP solves, each from its pair's pre-planned trajectory; 'pre-pl.': plans"
        " that chose a pre-planned trajectory; 'warm-up': building the live planner, its"
        " pre-planned candidates included; 'compiled': the NLPs solved over compiled"
        " functions, found in the cache: python -m planner compile)"
    )
    print(f"load average after: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
