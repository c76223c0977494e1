"""Measured speed of the planner: REMP solve times per robot and a full ``generate``.

    python benchmarks/planner.py [--robots A,B,C] [--quick] [--skip-solves]
                                 [--skip-generate] [--skip-cold]
                                 [--interpreted | --both]

Prints, per robot, the median and p95 of the REMP solves ``generate`` issues
(the greedy belief selection, static on its pairs and 20 traversal draws), the
belief-cost solves and the static (constant-belief) solves apart, each with its
count and how many failed (a static solve is the planner's ``solve_static``, its retry
toward another IK solution included), the median and p95 of the warm-started re-solve
(target moved 5 mm, warm start from the previous solution's primal and dual
values), over REMP's compiled NLP functions (planner.compiled; compiled into the cache
first where it has none) or, with ``--interpreted``, over CasADi's own evaluation of
them (``--both``: each robot both ways, one right after the other, in the same run);
then the wall time and peak memory (sum of the resident sets of the generate process
and its workers) of a full default ``python -m planner generate`` with the ground-truth
cache warm, and
the cold ground-truth time. The machine's load average is printed beside the
figures: other work on the same cores inflates them.
"""

from __future__ import annotations

import argparse
import os
import resource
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

from planner.bundle import build_planner  # noqa: E402
from planner.config import load_config  # noqa: E402
from planner.reachability import cache_dir, compute_ground_truth, ground_truth  # noqa: E402
from planner.robot import load_robot  # noqa: E402
from planner.taskplan import greedy, on_pairs  # noqa: E402
from planner.traversal import traversal_demos  # noqa: E402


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


def children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def run_measured(cmd: list[str], env: dict[str, str]) -> tuple[float, int, int, float]:
    """Wall seconds, peak tree RSS, return code and CPU seconds (process tree) of a command."""
    cpu0 = children_cpu()
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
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
    return time.perf_counter() - t0, peak, code, children_cpu() - cpu0


def solve_times(name: str, n_seeds: int, interpreted: bool) -> dict[str, list[float]]:
    """Every REMP solve of one robot's greedy belief selection, static on its pairs, and of
    ``n_seeds`` traversal draws (the solves ``generate`` issues), plus warm re-solves;
    over the compiled NLP functions (compiled first where the cache has none) unless
    ``interpreted``."""
    config = load_config().for_robot(name)
    planner = build_planner(load_robot(name), config)
    remp = planner.remp
    if interpreted:
        remp.unload_compiled()
    else:
        t0 = time.perf_counter()
        spent = remp.compile(cache_dir())
        if any(spent.values()):
            print(f"  ({name}: NLP compiled in {time.perf_counter() - t0:.1f} s)", flush=True)
    keys = ("static", "belief", "cpu", "warm", "iter", "static_failed", "belief_failed")
    out: dict[str, list[float]] = {k: [] for k in keys}
    solve, solve_static = remp.solve, planner.solve_static

    def record(kind: str, res, t0: float, c0: float) -> None:
        out[kind].append(time.perf_counter() - t0)
        out["cpu"].append(time.process_time() - c0)
        if not res.success:
            out[f"{kind}_failed"].append(1.0)

    def timed(start_q, target, belief, **kwargs):
        t0, c0 = time.perf_counter(), time.process_time()
        res = solve(start_q, target, belief, **kwargs)
        if np.ptp(belief) != 0:  # static solves are timed whole, retry included, below
            record("belief", res, t0, c0)
        return res

    def timed_static(start_q, target, target_q, check=True):
        t0, c0 = time.perf_counter(), time.process_time()
        res = solve_static(start_q, target, target_q, check=False)
        record("static", res, t0, c0)
        return res.raise_for_status() if check else res

    remp.solve = timed  # type: ignore[method-assign]
    planner.solve_static = timed_static  # type: ignore[method-assign]
    belief = greedy(planner, config.demos_per_robot, "belief")
    on_pairs(planner, belief, "static")  # static shows belief's pairs (static cost)
    for seed in range(n_seeds):
        traversal_demos(
            planner, config.demos_per_robot, seed, config.traversal, config.taskplan.target_margin
        )
    remp.solve = solve  # type: ignore[method-assign]
    planner.solve_static = solve_static  # type: ignore[method-assign]
    b0 = np.full(remp.belief_shape, model_prior(planner))
    for pair in planner.pairs:
        static = planner.static_for(pair)
        if not static.success:
            continue
        target = planner.targets[pair[1]]
        nudged = target + np.array([0.005, 0.0]) * (1 if target[0] < 0 else -1)
        t0 = time.perf_counter()
        warm = remp.solve(planner.starts[pair[0]], nudged, b0, warm_start=static, check=False)
        out["warm"].append(time.perf_counter() - t0)
        out["iter"].append(warm.iterations)
    return out


def model_prior(planner) -> float:
    return float(planner.model.prior)


def ms(values: list[float], q: float) -> str:
    return f"{1000 * float(np.percentile(values, q)):.1f}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", help="comma-separated robot names (default: the config's)")
    parser.add_argument("--quick", action="store_true", help="fewer solves per robot")
    parser.add_argument("--skip-solves", action="store_true")
    parser.add_argument("--skip-generate", action="store_true")
    parser.add_argument("--skip-cold", action="store_true")
    parser.add_argument(
        "--interpreted",
        action="store_true",
        help="solve over CasADi's own evaluation of the NLP, not the compiled functions",
    )
    parser.add_argument(
        "--both",
        action="store_true",
        help="each robot's solves both ways, one after the other in this run: two rows",
    )
    args = parser.parse_args()
    command = "python benchmarks/planner.py " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    print(f"command: {command.strip()}")
    print(
        f"machine: {os.cpu_count()} cores, load average before: "
        f"{' '.join(f'{v:.2f}' for v in os.getloadavg())}"
    )
    config = load_config()
    robots = args.robots.split(",") if args.robots else list(config.robots)
    for name in robots:  # make sure the cache is warm for the solve benchmark
        ground_truth(load_robot(name), config.ground_truth.resolution[name], workers=config.workers)

    n_seeds = 3 if args.quick else 20
    if not args.skip_solves:
        print(
            "\nREMP solve times (ms, wall), belief-cost and static solves apart; 'cpu med': "
            "this process's CPU time per solve (both kinds); 'failed': solves that did not "
            "succeed (skipped by the planning); NLP functions: "
            + (
                "each robot over CasADi's own evaluation ('interp'), then compiled ('comp')"
                if args.both
                else "CasADi's own evaluation"
                if args.interpreted
                else "compiled (planner.compiled)"
            )
        )
        print(
            f"{'robot':6} {'belief n':>8} {'med':>6} {'p95':>6} {'failed':>6} "
            f"{'static n':>8} {'med':>6} {'p95':>6} {'failed':>6} {'cpu med':>7} "
            f"{'warm n':>6} {'med':>6} {'p95':>6} {'iters':>5}"
        )
    ways = [True, False] if args.both else [args.interpreted]
    for name in [] if args.skip_solves else robots:
        for interpreted in ways:
            t = solve_times(name, n_seeds, interpreted)
            label = f"{name} {'interp' if interpreted else 'comp  '}" if args.both else name
            print(
                f"{label:6} {len(t['belief']):8d} {ms(t['belief'], 50):>6} "
                f"{ms(t['belief'], 95):>6} "
                f"{len(t['belief_failed']):6d} {len(t['static']):8d} {ms(t['static'], 50):>6} "
                f"{ms(t['static'], 95):>6} {len(t['static_failed']):6d} {ms(t['cpu'], 50):>7} "
                f"{len(t['warm']):6d} {ms(t['warm'], 50):>6} {ms(t['warm'], 95):>6} "
                f"{float(np.median(t['iter'])):>5.0f}"
            )

    if not args.skip_generate:
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "stimuli.json"
            cmd = [sys.executable, "-m", "planner", "generate", "--out", str(out), "--quiet"]
            wall, peak, code, cpu = run_measured(cmd, dict(os.environ))
            print(
                f"\nfull default generate (ground-truth cache warm): {wall:.1f} s wall, "
                f"{cpu:.1f} s CPU (process tree), peak memory {peak / 2**20:.0f} MiB "
                f"(process tree), exit {code}"
            )
            print(f"  command: python -m planner generate --out {out.name} --quiet")
    if not args.skip_cold:
        print("\ncold ground truth (no cache):")
        for name in robots:
            t0, c0, k0 = time.perf_counter(), time.process_time(), children_cpu()
            gt = compute_ground_truth(
                load_robot(name), config.ground_truth.resolution[name], workers=config.workers
            )
            cpu = time.process_time() - c0 + children_cpu() - k0
            print(
                f"  {name}: {time.perf_counter() - t0:.1f} s wall, {cpu:.1f} s CPU, for "
                f"{gt.reachable.size} nodes at {config.ground_truth.resolution[name]} m"
            )
    print(f"\nload average after: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
