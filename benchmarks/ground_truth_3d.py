"""A 3D robot's ground truth: how long it takes, on the local pool or on Ray, and what it is.

    python benchmarks/ground_truth_3d.py [--robot C3d] [--resolution R] [--workers 2]
                                         [--ray [ADDRESS]] [--keep DIR]

Computes the ground truth from scratch (in a fresh cache directory, removed after; with
``--keep DIR``, stored in DIR's cache, which must not hold it yet) and prints
the grid, the time, the reachable share of the box and of each height, and how many query
points and objects are reachable. ``--resolution`` defaults to the robot file's.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# This folder's planner.py (the speed benchmark) is not the planner package.
HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != HERE]


def main() -> int:
    from planner.config import GroundTruthParams
    from planner.parallel import RAY_LOCAL
    from planner.reachability import classify_points, ground_truth, query_points
    from planner.robot import load_robot

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--robot", default="C3d")
    parser.add_argument("--resolution", type=float, default=None)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--ray", nargs="?", const=RAY_LOCAL, default=None)
    parser.add_argument("--keep", type=Path, default=None, help="a planner cache to store it in")
    args = parser.parse_args()

    robot = load_robot(args.robot)
    if not robot.is_3d:
        print(f"robot {robot.name} is not a 3D robot", file=sys.stderr)
        return 2
    resolution = args.resolution or GroundTruthParams(resolution={}).for_robot(robot)
    where = f"Ray ({args.ray})" if args.ray else f"a pool of {args.workers}"
    with tempfile.TemporaryDirectory(prefix="gt3d-") as scratch:
        directory = args.keep or Path(scratch)
        t0 = time.perf_counter()
        gt = ground_truth(robot, resolution, args.workers, directory, ray=args.ray)
        seconds = time.perf_counter() - t0
    if gt.cached:
        print(f"{directory} holds this ground truth already: no time to measure", file=sys.stderr)
        return 2
    assert gt.zs is not None
    nx, ny, nz = gt.reachable.shape
    print(f"{robot.name}: {nx} x {ny} x {nz} = {gt.reachable.size} nodes at {resolution} m")
    print(f"ground truth on {where}: {seconds:.1f} s")
    print(f"reachable: {100 * gt.reachable.mean():.1f} % of the box")
    for k, z in enumerate(gt.zs):
        print(f"  z = {z:.3f} m: {100 * gt.reachable[:, :, k].mean():.1f} %")
    qp = query_points(robot)
    print(f"query points reachable: {int(classify_points(robot, qp).sum())} / {len(qp)}")
    objects = np.array([[o[k] for k in robot.axes] for o in robot.objects])
    reach = classify_points(robot, objects)
    print(
        "objects: "
        + ", ".join(
            f"{o['id']} {'yes' if r else 'no'}" for o, r in zip(robot.objects, reach, strict=True)
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
