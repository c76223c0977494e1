"""How long a researcher's own robot takes from its URDF to the study's stimuli.

    python benchmarks/robot_pipeline.py [--workers 2] [--keep DIR]

Runs the three commands of docs/robots.md for the Panda, each as its own process, in a
fresh cache directory (nothing reused from an earlier run), and prints each one's wall
time and the total:

1. ``python -m planner robot import`` of ``panda_description``'s URDF (the shipped
   robot file's options);
2. the ground truth at the study's grid (``ground_truth`` with ``--workers`` processes);
3. ``python -m planner generate --robot FILE`` with the shipped config (tuned-v1) whose
   ``robots`` is ``[]``, so the bundle holds the Panda alone (the cache directory is the
   same, so it reuses step 2's ground truth).

The machine's load average is printed before and after: the figure is only comparable
between quiet runs.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
# This folder's planner.py (the speed benchmark) is not the planner package.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != HERE]

IMPORT_OPTIONS = [
    "--base",
    "panda_link0",
    "--tip",
    "panda_hand_tcp",
    "--fixed",
    "panda_finger_joint1=0.02",
    "--fixed",
    "panda_finger_joint2=0.02",
    "--name",
    "panda",
    "--plane",
    "0.15",
    "--approach",
    "down",
    "--table",
    "0",
    "--workspace=-0.85,0.85,0.0,0.85",
    "--object=0.2,0.4",
    "--object=-0.4,0.3",
    "--object=0.55,0.75",
    "--object=-0.7,0.7",
]

GROUND_TRUTH = """
import sys
from planner.config import load_config
from planner.reachability import ground_truth
from planner.robot import load_robot
robot = load_robot(sys.argv[1])
resolution = load_config(None).ground_truth.for_robot(robot)
gt = ground_truth(robot, resolution, workers=int(sys.argv[2]))
print(f"{int(gt.reachable.sum())} of {gt.reachable.size} grid points reachable at {resolution} m")
"""


def run(label: str, argv: list[str], env: dict[str, str]) -> float:
    print(f"{label} ...", flush=True)
    start = time.perf_counter()
    done = subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if done.returncode != 0:
        sys.exit(f"{label} failed ({done.returncode}):\n{done.stderr[-2000:]}")
    last = (done.stdout.strip().splitlines() or [""])[-1]
    print(f"  {seconds:7.1f} s  {last[:100]}", flush=True)
    return seconds


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--workers", type=int, default=2, help="processes for the ground truth and generate"
    )
    parser.add_argument("--keep", type=Path, default=None, help="keep the files in DIR")
    args = parser.parse_args()

    from planner.meshes import description_dir

    urdf = description_dir("panda_description") / "urdf" / "panda.urdf"
    work = Path(tempfile.mkdtemp(prefix="robot-pipeline-"))
    env = {**os.environ, "CALIB_CACHE_DIR": str(work / "cache"), "PYTHONPATH": str(ROOT)}
    robot_file = work / "panda.json"
    config = work / "config.json"
    tuned = json.loads((ROOT / "planner" / "configs" / "tuned-v1.json").read_text())
    config.write_text(json.dumps({**tuned, "version": "robot-pipeline", "robots": []}))
    print(f"load average before: {os.getloadavg()[0]:.2f} ({os.cpu_count()} cores)")
    py = sys.executable
    times = {
        "import": run(
            "robot import",
            [py, "-m", "planner", "robot", "import", str(urdf), *IMPORT_OPTIONS]
            + ["--out", str(robot_file)],
            env,
        ),
        "ground truth": run(
            "ground truth", [py, "-c", GROUND_TRUTH, str(robot_file), str(args.workers)], env
        ),
        "generate": run(
            "generate",
            [py, "-m", "planner", "generate", "--out", str(work / "stimuli.json")]
            + ["--robot", str(robot_file), "--config", str(config), "--quiet"]
            + ["--workers", str(args.workers)],
            env,
        ),
    }
    total = sum(times.values())
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    for label, seconds in times.items():
        print(f"{label:>14}: {seconds:7.1f} s")
    print(f"{'total':>14}: {total:7.1f} s ({total / 60:.1f} min; target 10 min)")
    if args.keep:
        args.keep.mkdir(parents=True, exist_ok=True)
        for name in ("panda.json", "stimuli.json"):
            shutil.copy(work / name, args.keep / name)
    shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
