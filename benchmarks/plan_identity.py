"""Whether a change plans the shipped robots exactly as before: save, then compare.

    python benchmarks/plan_identity.py save FILE [--robots A,B,C]
    python benchmarks/plan_identity.py compare BEFORE AFTER

``save`` plans each robot on the exact run's reduced S x G (2 starts x 5 targets): every
pair's static solve, the greedy belief selection for T = 3, and the ground truth, and
writes the arrays to FILE (``.npz``). Run it on a checkout before a change and on one
after it (``PYTHONPATH=CHECKOUT``; the same ``CALIB_CACHE_DIR`` for both reuses the
ground truth, a fresh one for each recomputes it), then ``compare`` prints how many
arrays it compared and which differ (bit for bit, NaN for a failed solve).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

# This folder's planner.py (the speed benchmark) is not the planner package: the package is
# the one PYTHONPATH names, else the installed one.
HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != HERE]


def save(path: Path, robots: list[str]) -> int:
    from planner.bundle import build_planner
    from planner.config import load_config
    from planner.exact import reduced
    from planner.robot import load_robot
    from planner.taskplan import greedy

    out: dict[str, np.ndarray] = {}
    for name in robots:
        planner = build_planner(load_robot(name), reduced(load_config(None), 2, 5).for_robot(name))
        for pair in planner.pairs:
            res = planner.static_for(pair)
            out[f"{name}-static-{pair}"] = res.q if res.success else np.array([np.nan])
        for i, demo in enumerate(greedy(planner, 3, "belief")):
            out[f"{name}-belief-{i}"] = demo.result.q
        out[f"{name}-ground-truth"] = np.asarray(planner.gt.flat, dtype=float)
    np.savez(path, **out)
    print(f"{path}: {len(out)} arrays")
    return 0


def compare(before: Path, after: Path) -> int:
    a, b = np.load(before), np.load(after)
    if sorted(a.files) != sorted(b.files):
        print(f"different arrays: {sorted(set(a.files) ^ set(b.files))}")
        return 1
    differ = [
        k
        for k in a.files
        if a[k].shape != b[k].shape or not np.array_equal(a[k], b[k], equal_nan=True)
    ]
    print(f"compared {len(a.files)} arrays; differing: {differ or 'none'}")
    return 1 if differ else 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)
    s = sub.add_parser("save")
    s.add_argument("file", type=Path)
    s.add_argument("--robots", default="A,B,C")
    c = sub.add_parser("compare")
    c.add_argument("before", type=Path)
    c.add_argument("after", type=Path)
    args = ap.parse_args()
    if args.command == "save":
        return save(args.file, [r for r in args.robots.split(",") if r])
    return compare(args.before, args.after)


if __name__ == "__main__":
    sys.exit(main())
