"""How much of the PR2's reach its body removes: ground truth with and without the body.

    python benchmarks/body_reach.py [--robot C] [--workers N]

Computes the robot's ground truth (the default config's grid resolution, the query
points and the objects) twice: from its robot file, and from a copy without the body
(``collision.body`` and ``collision.tucked_left_arm`` removed; the table, the clearance and
everything else kept), then prints how many grid nodes, query points and objects change
from reachable to unreachable (and back) because of the body. Uses the ground-truth
cache (``CALIB_CACHE_DIR``) for both.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from planner.config import load_config  # noqa: E402
from planner.reachability import classify_points, ground_truth, query_points  # noqa: E402
from planner.robot import load_robot  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="C")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    print(f"command: python benchmarks/body_reach.py {shlex.join(sys.argv[1:])}".strip())
    robot = load_robot(args.robot)
    if "collision" not in robot.data:
        print(f"robot {robot.name} has no body")
        return 0
    data = json.loads(robot.path.read_text())
    data["collision"].pop("body", None)
    data["collision"].pop("tucked_left_arm", None)
    resolution = load_config().ground_truth.resolution[robot.name]
    with tempfile.TemporaryDirectory() as tmp:
        bare_path = Path(tmp) / f"{robot.name}.json"
        bare_path.write_text(json.dumps(data, indent=2) + "\n")
        bare = load_robot(bare_path)
        objects = np.array([[o["x"], o["y"]] for o in robot.objects])
        rows = []
        for label, r in (("with the body", robot), ("without the body", bare)):
            t0 = time.perf_counter()
            gt = ground_truth(r, resolution, workers=args.workers)
            qp = classify_points(r, query_points(r))
            ob = classify_points(r, objects)
            rows.append((label, gt.reachable.ravel(), qp, ob, time.perf_counter() - t0))
    (_, g1, q1, o1, _), (_, g0, q0, o0, _) = rows
    for label, g, q, o, seconds in rows:
        print(
            f"{label:17}: grid {int(g.sum())}/{g.size} reachable ({100 * g.mean():.1f} %), "
            f"query points {int(q.sum())}/{q.size}, objects {int(o.sum())}/{o.size} "
            f"({seconds:.0f} s)"
        )
    for what, with_, without in (
        ("grid nodes", g1, g0),
        ("query points", q1, q0),
        ("objects", o1, o0),
    ):
        lost = int((without & ~with_).sum())
        gained = int((with_ & ~without).sum())
        print(
            f"{what}: {lost} of {int(without.sum())} reachable without the body are not with it "
            f"({100 * lost / max(int(without.sum()), 1):.1f} %); {gained} the other way"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
