"""Measured speed of the planner: REMP solve times per robot and a full ``generate``.

    python benchmarks/planner.py [--quick] [--skip-generate] [--skip-cold]

Prints, per robot, the median and p95 of REMP solves as the task planning
issues them (static: cold start from the joint-space line to an IK solution;
belief: after one demonstration, initialised from the static solution), the
median warm-started re-solve (target moved 5 mm, warm start from the previous
solution's primal and dual values), then the wall time and peak memory (sum
of the resident sets of the generate process and its workers) of a full
default ``python -m planner generate`` with the ground-truth cache warm, and
the cold ground-truth time. The machine's load average is printed beside the
figures: other work on the same cores inflates them.
"""

from __future__ import annotations

import argparse
import os
import shlex
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from planner import belief as bm  # noqa: E402
from planner.bundle import build_planner  # noqa: E402
from planner.config import load_config  # noqa: E402
from planner.reachability import compute_ground_truth, ground_truth  # noqa: E402
from planner.robot import load_robot  # noqa: E402


def tree_rss(pid: int) -> int:
    """Resident bytes of ``pid`` and all its descendants (Linux /proc)."""
    children: dict[int, list[int]] = {}
    rss: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            pages = int((entry / "statm").read_text().split()[1])
        except (OSError, ValueError, IndexError):
            continue
        p = int(entry.name)
        children.setdefault(ppid, []).append(p)
        rss[p] = pages * os.sysconf("SC_PAGE_SIZE")
    total, stack = 0, [pid]
    while stack:
        p = stack.pop()
        total += rss.get(p, 0)
        stack.extend(children.get(p, []))
    return total


def run_measured(cmd: list[str], env: dict[str, str]) -> tuple[float, int, int]:
    """Wall seconds, peak tree RSS and return code of a command."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    peak = 0
    done = threading.Event()

    def poll() -> None:
        nonlocal peak
        while not done.is_set():
            peak = max(peak, tree_rss(proc.pid))
            time.sleep(0.05)

    thread = threading.Thread(target=poll, daemon=True)
    thread.start()
    code = proc.wait()
    done.set()
    thread.join()
    return time.perf_counter() - t0, peak, code


def solve_times(name: str, n_pairs: int) -> dict[str, list[float]]:
    config = load_config().for_robot(name)
    planner = build_planner(load_robot(name), config)
    model, remp = planner.model, planner.remp
    b0 = np.full(remp.belief_shape, model.prior)
    pairs = planner.pairs[:n_pairs]
    out: dict[str, list[float]] = {"static": [], "belief": [], "warm": [], "iter": [],
                                   "cpu": []}
    first = planner.static_for(pairs[0]).raise_for_status()
    belief = bm.belief_after(model, remp.belief_points, [first.ee],
                             planner.robot.workspace_scale).reshape(remp.belief_shape)
    for s, g in pairs:
        start, target = planner.starts[s], planner.targets[g]
        goals = planner.goals_for(planner.target_q[g]) or None
        t0, c0 = time.perf_counter(), time.process_time()
        static = remp.solve(start, target, b0, goals=goals)
        out["static"].append(time.perf_counter() - t0)
        out["cpu"].append(time.process_time() - c0)
        t0, c0 = time.perf_counter(), time.process_time()
        remp.solve(start, target, belief, init=static.q)
        out["belief"].append(time.perf_counter() - t0)
        out["cpu"].append(time.process_time() - c0)
        nudged = target + np.array([0.005, 0.0]) * (1 if target[0] < 0 else -1)
        t0 = time.perf_counter()
        warm = remp.solve(start, nudged, b0, warm_start=static, check=False)
        out["warm"].append(time.perf_counter() - t0)
        out["iter"].append(warm.iterations)
    return out


def ms(values: list[float], q: float) -> str:
    return f"{1000 * float(np.percentile(values, q)):.1f}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer solves per robot")
    parser.add_argument("--skip-generate", action="store_true")
    parser.add_argument("--skip-cold", action="store_true")
    args = parser.parse_args()
    command = "python benchmarks/planner.py " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    print(f"command: {command.strip()}")
    print(f"machine: {os.cpu_count()} cores, load average before: "
          f"{' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    config = load_config()
    for name in config.robots:  # make sure the cache is warm for the solve benchmark
        ground_truth(load_robot(name), config.ground_truth.resolution[name],
                     workers=config.workers)

    n_pairs = 8 if args.quick else 24
    print("\nREMP solve times (ms, wall; 'cpu med': this process's CPU time per solve,"
          " static and belief together):")
    print(f"{'robot':6} {'n':>3} {'static med':>10} {'p95':>7} {'belief med':>10} {'p95':>7} "
          f"{'all med':>8} {'p95':>7} {'cpu med':>8} {'warm med':>9} {'p95':>7} "
          f"{'warm iters':>10}")
    for name in config.robots:
        t = solve_times(name, n_pairs)
        both = t["static"] + t["belief"]
        print(f"{name:6} {len(t['static']):3d} {ms(t['static'], 50):>10} {ms(t['static'], 95):>7} "
              f"{ms(t['belief'], 50):>10} {ms(t['belief'], 95):>7} {ms(both, 50):>8} "
              f"{ms(both, 95):>7} {ms(t['cpu'], 50):>8} {ms(t['warm'], 50):>9} "
              f"{ms(t['warm'], 95):>7} "
              f"{float(np.median(t['iter'])):>10.0f}")

    if not args.skip_generate:
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "stimuli.json"
            cmd = [sys.executable, "-m", "planner", "generate", "--out", str(out), "--quiet"]
            wall, peak, code = run_measured(cmd, dict(os.environ))
            print(f"\nfull default generate (ground-truth cache warm): {wall:.1f} s wall, "
                  f"peak memory {peak / 2**20:.0f} MiB (process tree), exit {code}")
            print(f"  command: python -m planner generate --out {out.name} --quiet")
    if not args.skip_cold:
        print("\ncold ground truth (no cache):")
        for name in config.robots:
            t0 = time.perf_counter()
            gt = compute_ground_truth(load_robot(name), config.ground_truth.resolution[name],
                                      workers=config.workers)
            print(f"  {name}: {time.perf_counter() - t0:.1f} s for {gt.reachable.size} nodes "
                  f"at {config.ground_truth.resolution[name]} m")
    print(f"\nload average after: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
