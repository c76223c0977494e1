"""A burst of simultaneous probes of the adaptive condition, and what it does to everyone
else: the other participants' request latency, and how many planned demonstrations fall
back.

    python benchmarks/probe_burst.py [--probers 30] [--observers 10]
        [--adaptive-config FILE] [--adaptive-budget S] [--adaptive-workers N]
        [--database sqlite|postgresql] [--workers 1]

Starts a server (``python -m app serve``) on a fresh database with a study config whose
only condition is adaptive. ``--probers`` bots take the study up to their first probe
step and wait there; ``--observers`` other bots take it up to their first estimate and
then ask for their session (``GET /api/session``, what every page load and step change
asks) every 50 ms. Then every prober sends its probe at once (a gate opens), and each
one's planned demonstration is planned live in the solver processes. Prints:
- the observers' latency during the burst (from the gate until the last probe answered
  and 2 s more): n, p50, p95, p99, max; and before the burst, for comparison;
- the probes' own latency (their answer, which does not wait for the plan);
- the planned demonstrations: how many were planned and how many fell back, and why
  (benchmarks/load.py's report);
- the machine's load average.

The section-11 target: the observers' p99 stays at or under 200 ms during the burst.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import random
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from load import (  # noqa: E402
    Bot,
    RandomPolicy,
    Stats,
    bot_client,
    comprehension_answers,
    report_live_planning,
    start_study_server,
)

from app.participant_client import Call, drive_async, take_study  # noqa: E402

POLL_S = 0.05


def percentiles(values: list[float]) -> str:
    if not values:
        return "n 0"
    ms = np.array(values) * 1000
    p50, p95, p99 = np.percentile(ms, [50, 95, 99])
    return (
        f"n {len(ms)}, p50 {p50:.1f} ms, p95 {p95:.1f} ms, p99 {p99:.1f} ms, max {ms.max():.1f} ms"
    )


async def walk_to(base_url: str, worker: str, until: str, seed: int) -> tuple[Any, Any]:
    """A bot's client and its walk, stopped before the first step of kind ``until``."""
    client = bot_client(base_url)
    bot = Bot(client, Stats(), None, random.Random(seed), comprehension_answers())
    script = take_study(bot.identity(worker), RandomPolicy(bot.rng, bot.answers), until)
    walk = await drive_async(script, bot.send, asyncio.sleep)
    return client, walk


async def burst(args: argparse.Namespace, base_url: str, prefix: str) -> None:
    gate = asyncio.Event()
    done = asyncio.Event()
    before: list[float] = []
    during: list[float] = []
    probe_latency: list[float] = []
    refused: list[str] = []
    burst_started = 0.0

    semaphore = asyncio.Semaphore(8)

    async def ready(worker: str, until: str, seed: int) -> tuple[Any, Any]:
        async with semaphore:
            return await walk_to(base_url, worker, until, seed)

    print(f"walking {args.probers} probers to their first probe, {args.observers} observers ...")
    t0 = time.perf_counter()
    probers = await asyncio.gather(
        *(ready(f"{prefix}p{i:03d}", "probe", i) for i in range(args.probers))
    )
    observers = await asyncio.gather(
        *(ready(f"{prefix}o{i:03d}", "estimate", 1000 + i) for i in range(args.observers))
    )
    print(f"  ready in {time.perf_counter() - t0:.1f} s")

    async def observe(client: Any, walk: Any) -> None:
        headers = {"Authorization": f"Bearer {walk.session['token']}"}
        while not done.is_set():
            started = time.perf_counter()
            async with client.get("/api/session", headers=headers) as response:
                await response.read()
                if response.status != 200:
                    refused.append(f"GET /api/session {response.status}")
            (during if gate.is_set() else before).append(time.perf_counter() - started)
            await asyncio.sleep(POLL_S)

    async def probe(client: Any, walk: Any) -> None:
        step = walk.session["step"]
        robot = walk.robots[step["robot"]]
        selected = [p["index"] for p in robot.points if random.random() < 0.5]
        call = Call(
            "POST",
            f"/api/robots/{robot.name}/probe",
            "POST probe",
            {"selected": selected},
            walk.session["token"],
        )
        await gate.wait()
        started = time.perf_counter()
        async with client.post(call.path, json=call.body, headers=call.headers()) as response:
            await response.read()
            if response.status != 200:
                refused.append(f"POST probe {response.status}")
        probe_latency.append(time.perf_counter() - started)

    watchers = [asyncio.create_task(observe(c, w)) for c, w in observers]
    await asyncio.sleep(2.0)  # the observers' latency before the burst
    probes = [asyncio.create_task(probe(c, w)) for c, w in probers]
    await asyncio.sleep(0.2)
    burst_started = time.perf_counter()
    gate.set()
    await asyncio.gather(*probes)
    # The plans run on after the probes' answers: watch while they do (the budget, and
    # a little more).
    await asyncio.sleep(max(2.0, float(args.adaptive_budget or 1.0) + 2.0))
    done.set()
    await asyncio.gather(*watchers)
    seconds = time.perf_counter() - burst_started
    for client, _ in (*probers, *observers):
        await client.close()
    print(f"\nburst of {args.probers} probes, watched for {seconds:.1f} s:")
    print(f"  observers before the burst: {percentiles(before)}")
    print(f"  observers during the burst: {percentiles(during)}")
    print(f"  the probes' answers:        {percentiles(probe_latency)}")
    if refused:
        print(f"  refused: {len(refused)}, e.g. {refused[:3]}")


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--probers", type=int, default=30)
    parser.add_argument("--observers", type=int, default=10)
    parser.add_argument("--database", choices=["sqlite", "postgresql"], default="sqlite")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--stimuli", type=Path, default=ROOT / "var" / "stimuli.json")
    parser.add_argument("--adaptive-config", type=Path, help="the live planner's config")
    parser.add_argument("--adaptive-budget", type=float, help="seconds per planned demo")
    parser.add_argument("--adaptive-workers", type=int, help="solver processes per worker")
    args = parser.parse_args()
    args.adaptive = args.probers + args.observers
    print(
        "command: python benchmarks/probe_burst.py "
        + " ".join(shlex.quote(a) for a in sys.argv[1:])
    )
    server, postgres, database_url = start_study_server(args, "calib-burst-", 600)
    prefix = f"burst-{int(time.time())}-"
    try:
        asyncio.run(burst(args, server.base_url, prefix))
        problems = report_live_planning(database_url, prefix)
        print(f"  load average: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
        for problem in problems:
            print(f"  problem: {problem}")
    finally:
        server.stop()
        if postgres:
            postgres.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
