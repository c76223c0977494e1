"""Every REMP solve of ``python -m planner exact`` for one robot, for a bounded time.

    python benchmarks/exact_solves.py [--robot C] [--seconds 300] [--starts 2]
                                      [--targets 5] [--max-demos 4] [--json FILE]

Runs the exact run's comparison (greedy, then Algorithm 3's tree) for ``--robot`` and,
every 30 s and at the end (after ``--seconds`` or when the run finishes), prints how
many solves it made, their median, p99 and longest time, and per kind of start (a warm
start from the pair's previous solution, the static solution as the initial guess, the
joint-space line) and per problem solved (without the body's rows, or with them) their
count, time, Ipopt iterations, seconds an iteration and failures. The machine's load
average is printed beside the figures: other work on the same cores inflates them.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import planner  # noqa: E402
from planner import remp as rm  # noqa: E402
from planner.config import load_config  # noqa: E402
from planner.exact import compare, reduced  # noqa: E402

Call = tuple[str, str, bool, int, float]  # start kind, problem, success, iterations, s


def record(calls: list[Call]) -> None:
    """Wrap :meth:`Remp.solve` so that each solve appends a :data:`Call`."""
    solve = rm.Remp.solve

    def timed(self: rm.Remp, *args: Any, **kwargs: Any) -> rm.RempResult:
        res = solve(self, *args, **kwargs)
        if kwargs.get("warm_start") is not None:
            kind = "warm"
        elif kwargs.get("init") is not None:
            kind = "init"
        else:
            kind = "line"
        calls.append((kind, res._nlp, bool(res.success), int(res.iterations), res.seconds))
        return res

    rm.Remp.solve = timed  # type: ignore[method-assign]


def summary(calls: list[Call], elapsed: float) -> dict[str, Any]:
    secs = np.array([c[4] for c in calls]) if calls else np.zeros(1)
    out: dict[str, Any] = {
        "planner": planner.__version__,
        "elapsed_s": round(elapsed, 1),
        "load": round(os.getloadavg()[0], 1),
        "solves": len(calls),
        "median_s": round(float(np.median(secs)), 3),
        "p99_s": round(float(np.quantile(secs, 0.99)), 3),
        "max_s": round(float(secs.max()), 2),
    }
    for axis, index in (("start", 0), ("problem", 1)):
        for key in sorted({c[index] for c in calls}):
            group = [c for c in calls if c[index] == key]
            seconds = sum(c[4] for c in group)
            iterations = sum(c[3] for c in group)
            out[f"{axis}={key}"] = {
                "solves": len(group),
                "seconds": round(seconds, 1),
                "mean_iterations": round(iterations / len(group), 1),
                "s_per_iteration": round(seconds / max(iterations, 1), 4),
                "failed": sum(1 for c in group if not c[2]),
            }
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robot", default="C")
    ap.add_argument("--seconds", type=float, default=300.0, help="stop after (default 300)")
    ap.add_argument("--starts", type=int, default=2)
    ap.add_argument("--targets", type=int, default=5)
    ap.add_argument("--max-demos", type=int, default=4)
    ap.add_argument("--json", type=Path, default=None, help="write the last summary here")
    args = ap.parse_args()

    calls: list[Call] = []
    record(calls)
    t0 = time.perf_counter()
    lock = threading.Lock()

    def report() -> None:
        with lock:
            out = summary(list(calls), time.perf_counter() - t0)
            print(json.dumps(out), flush=True)
            if args.json is not None:
                args.json.write_text(json.dumps(out, indent=1) + "\n")

    def every_30_s() -> None:
        while True:
            time.sleep(min(30.0, max(0.1, args.seconds - (time.perf_counter() - t0))))
            report()
            if time.perf_counter() - t0 >= args.seconds:
                os._exit(0)  # the run is cut here: the figures so far are the result

    threading.Thread(target=every_30_s, daemon=True).start()
    config = reduced(load_config(None), args.starts, args.targets)
    compare(args.robot, config, args.max_demos, quiet=False)
    report()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
