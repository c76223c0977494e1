"""Load on the study server: bots that take the whole study over HTTP.

    python benchmarks/load.py paced     --participants 1000 --concurrency 200
    python benchmarks/load.py saturated --participants 1000 --concurrency 200
    python benchmarks/load.py burst     --participants 200
    ... --database postgresql --workers 4
    python benchmarks/load.py paced --adaptive 50 --adaptive-config FILE

``CALIB_PARTICIPANT_STATEMENTS=core`` in the environment runs the server's participant
statements through SQLAlchemy's ``Connection.execute`` instead of on the driver (see
app/services/participant/participant_store.py), to measure what app/prepared.py saves.

``--adaptive N`` runs N participants of the adaptive condition (a study config whose only
condition is adaptive), N at a time unless ``--concurrency`` says otherwise, and reports
the live planning: the latency percentiles of the planned demonstrations (from the
probe's answer to the stored result), the fallback rate, and how many candidates each
planned demonstration solved (and what stopped the search).

Each run starts its own server (``python -m app serve``) on a fresh database (SQLite
file, or a throwaway PostgreSQL server), unless ``--url`` names a running one. A bot
answers like a participant (random selections, random picks, random ratings), with a
0.5-1.5 s pause between requests in ``paced`` mode and none in ``saturated``. It
prints throughput, latency percentiles per endpoint, errors and the server's memory,
then checks the database: every participant's answers stored exactly once and the
conditions balanced within one.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import shlex
import sys
import tempfile
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import aiohttp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.participant_client import (  # noqa: E402
    Answer,
    Call,
    Identity,
    RobotContext,
    drive_async,
    take_study,
)
from app.vocabulary import LIKERT_ITEMS  # noqa: E402
from tests.support.postgres import PostgresServer, start_server  # noqa: E402
from tests.support.server import LiveServer  # noqa: E402


class BotError(RuntimeError):
    pass


@dataclass
class Stats:
    latencies: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))
    errors: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    error_samples: list[str] = field(default_factory=list)
    completed: int = 0
    failed_bots: int = 0


class RandomPolicy:
    """A bot's choices: right answers, whole views, random points, picks and ratings."""

    def __init__(self, rng: random.Random, answers: dict[str, str]) -> None:
        self.rng = rng
        self.right = answers

    def answers(self, questions: Any, wrong: Any) -> dict[str, str]:
        return dict(self.right)

    def view_ms(self, demo: Any) -> float:
        return float(demo["duration_s"]) * 1000

    def estimate(self, robot: RobotContext) -> list[int]:
        return [p["index"] for p in robot.points if self.rng.random() < 0.5]

    def pick(self, robot: RobotContext, remaining: Any) -> str:
        return str(self.rng.choice(list(remaining)))

    def ratings(self, robot: RobotContext) -> dict[str, int]:
        return {item: self.rng.randint(1, 7) for item in LIKERT_ITEMS}

    def demographics(self) -> dict[str, Any]:
        return {"age": self.rng.randint(18, 70), "gender": "female", "feedback": None}


@dataclass
class Bot:
    """One participant's browser; the walk through the API is the shared client's."""

    client: aiohttp.ClientSession
    stats: Stats
    pause: tuple[float, float] | None
    rng: random.Random
    answers: dict[str, str]

    async def send(self, call: Call) -> Answer:
        if self.pause:
            await asyncio.sleep(self.rng.uniform(*self.pause))
        started = time.perf_counter()
        try:
            async with self.client.request(
                call.method, call.path, json=call.body, headers=call.headers()
            ) as response:
                content = await response.read()
        except (aiohttp.ClientError, TimeoutError) as exc:
            self.stats.errors[call.name] += 1
            self._sample(f"{call.name}: {type(exc).__name__} {exc}")
            raise BotError(call.name) from exc
        self.stats.latencies[call.name].append(time.perf_counter() - started)
        if response.status >= 400 and response.status not in call.accept:
            self.stats.errors[call.name] += 1
            self._sample(f"{call.name}: {response.status} {content[:200]!r}")
            raise BotError(call.name)
        return Answer(response.status, json.loads(content) if content else None)

    def _sample(self, message: str) -> None:
        if len(self.stats.error_samples) < 10:
            self.stats.error_samples.append(message)

    def identity(self, worker_id: str) -> Identity:
        return Identity(worker_id=worker_id, assignment_id=f"{worker_id}-A", hit_id="LOADTEST")

    async def create_session(self, worker_id: str) -> dict[str, Any]:
        call = Call("POST", "/api/sessions", "POST /api/sessions", self.identity(worker_id).body())
        return dict((await self.send(call)).data)

    async def run(self, worker_id: str) -> None:
        script = take_study(self.identity(worker_id), RandomPolicy(self.rng, self.answers))
        walk = await drive_async(script, self.send, asyncio.sleep)
        if not (walk.completion or {}).get("completion_code"):
            raise BotError("no completion code")
        self.stats.completed += 1


def bot_client(base_url: str) -> aiohttp.ClientSession:
    """A participant's browser: one keep-alive connection of its own.

    aiohttp rather than httpx: the bots share the server's 2 cores, and httpx costs
    about 1 ms of CPU a request (aiohttp 0.25 ms), so with httpx a saturated run
    measured the bots more than the server.
    """
    return aiohttp.ClientSession(
        base_url,
        connector=aiohttp.TCPConnector(limit=1),
        timeout=aiohttp.ClientTimeout(total=60),
    )


def comprehension_answers() -> dict[str, str]:
    from app.services.study.study_config import load_study_config

    config = load_study_config()
    return {q["id"]: q["answer"] for q in config.data["comprehension"]}


async def run_bots(
    base_url: str, prefix: str, n: int, concurrency: int, pause: tuple[float, float] | None
) -> tuple[Stats, float]:
    stats = Stats()
    answers = comprehension_answers()
    semaphore = asyncio.Semaphore(concurrency)

    async def one(i: int) -> None:
        async with semaphore, bot_client(base_url) as client:
            bot = Bot(client, stats, pause, random.Random(i), answers)
            try:
                await bot.run(f"{prefix}{i:05d}")
            except BotError:
                stats.failed_bots += 1

    started = time.perf_counter()
    await asyncio.gather(*(one(i) for i in range(n)))
    return stats, time.perf_counter() - started


async def run_burst(base_url: str, prefix: str, n: int) -> tuple[Stats, float]:
    """``n`` arrivals at once, each from a browser (a client and connection) of its own."""
    stats = Stats()
    gate = asyncio.Event()

    async def one(i: int) -> None:
        async with bot_client(base_url) as client:
            bot = Bot(client, stats, None, random.Random(i), {})
            await gate.wait()
            try:
                await bot.create_session(f"{prefix}{i:05d}")
                stats.completed += 1
            except BotError:
                stats.failed_bots += 1

    tasks = [asyncio.create_task(one(i)) for i in range(n)]
    await asyncio.sleep(0.5)
    started = time.perf_counter()
    gate.set()
    await asyncio.gather(*tasks)
    return stats, time.perf_counter() - started


def check_database(
    database_url: str, prefix: str, full_study: bool, n_conditions: int = 3
) -> list[str]:
    """What the database holds for this run's participants; returns the problems found."""
    from sqlalchemy import create_engine, text

    engine = create_engine(database_url)
    problems: list[str] = []
    with engine.connect() as connection:
        rows = connection.execute(
            text(
                "SELECT id, condition, status, step_index FROM participant "
                "WHERE worker_id LIKE :prefix"
            ),
            {"prefix": prefix + "%"},
        ).all()
        counts: dict[str, int] = defaultdict(int)
        for row in rows:
            counts[row.condition] += 1
        spread = max(counts.values()) - min(counts.values()) if counts else 0
        print(f"  conditions: {dict(sorted(counts.items()))} (spread {spread})")
        if len(counts) < n_conditions and len(rows) >= n_conditions:
            problems.append(f"only {len(counts)} conditions used")
        if spread > 1:
            problems.append(f"conditions differ by {spread} > 1")
        if not full_study:
            return problems
        ids = [row.id for row in rows]
        per_participant: dict[str, dict[int, int]] = {}
        for table in ("estimate", "rating", "demographics", "game_move", "demo_view"):
            result = connection.execute(
                text(
                    f"SELECT participant_id, count(*) AS n FROM {table} "
                    "WHERE participant_id IN (SELECT id FROM participant "
                    "WHERE worker_id LIKE :prefix) GROUP BY participant_id"
                ),
                {"prefix": prefix + "%"},
            ).all()
            per_participant[table] = {r.participant_id: r.n for r in result}
        stored = connection.execute(
            text("SELECT bundle FROM stimulus_set ORDER BY id DESC LIMIT 1")
        ).scalar_one()
        bundle = stored if isinstance(stored, dict) else json.loads(stored)
        n_queries = sum(len(r["query_points"]) for r in bundle["robots"].values())
        n_demos = sum(len(r["conditions"]["belief"]["demos"]) for r in bundle["robots"].values())
        expected = {"estimate": n_queries, "rating": 4 * len(bundle["robots"]), "demographics": 1}
        incomplete = [row.id for row in rows if row.status != "completed"]
        if incomplete:
            problems.append(f"{len(incomplete)} participants not completed")
        for table, n in expected.items():
            wrong = [i for i in ids if per_participant[table].get(i, 0) != n]
            if wrong:
                problems.append(f"{len(wrong)} participants without exactly {n} {table} rows")
        views_short = [i for i in ids if per_participant["demo_view"].get(i, 0) < n_demos]
        if views_short:
            problems.append(f"{len(views_short)} participants with fewer than {n_demos} views")
        moves_off = [
            i
            for i in ids
            if not 2 * len(bundle["robots"])
            <= per_participant["game_move"].get(i, 0)
            <= 4 * len(bundle["robots"])
        ]
        if moves_off:
            problems.append(f"{len(moves_off)} participants with an impossible number of moves")
        print(
            f"  stored: {len(rows)} participants, {sum(per_participant['estimate'].values())} "
            f"estimates, {sum(per_participant['game_move'].values())} moves, "
            f"{sum(per_participant['rating'].values())} ratings, "
            f"{sum(per_participant['demo_view'].values())} views"
        )
    engine.dispose()
    return problems


def report_live_planning(database_url: str, prefix: str) -> list[str]:
    """The adaptive participants' planned demonstrations: latency and fallbacks."""
    from sqlalchemy import create_engine, text

    engine = create_engine(database_url)
    with engine.connect() as connection:
        rows = connection.execute(
            text(
                "SELECT d.robot, d.status, d.fallback, d.seconds, d.solver_seconds, d.reason, "
                "d.plan "
                "FROM planned_demo d JOIN participant p ON p.id = d.participant_id "
                "WHERE p.worker_id LIKE :prefix"
            ),
            {"prefix": prefix + "%"},
        ).all()
    engine.dispose()
    problems: list[str] = []
    print("live planning:")
    if not rows:
        return ["no planned demonstrations"]
    pending = [r for r in rows if r.status == "pending"]
    if pending:
        problems.append(f"{len(pending)} demonstrations left pending")
    for robot in sorted({r.robot for r in rows}) + ["all"]:
        mine = [r for r in rows if robot in ("all", r.robot)]
        seconds = np.array([r.seconds for r in mine if r.seconds is not None]) * 1000
        fell = sum(bool(r.fallback) for r in mine)
        p50, p90, p99 = np.percentile(seconds, [50, 90, 99]) if len(seconds) else (0, 0, 0)
        print(
            f"  robot {robot}: {len(mine)} demos, p50 {p50:.0f} ms, p90 {p90:.0f} ms, "
            f"p99 {p99:.0f} ms, max {seconds.max() if len(seconds) else 0:.0f} ms; "
            f"fallback {fell} ({100 * fell / len(mine):.1f} %)"
        )
    reasons: dict[str, int] = defaultdict(int)
    for r in rows:
        if r.fallback:
            reasons[(r.reason or "")[:60]] += 1
    for reason, count in sorted(reasons.items(), key=lambda kv: -kv[1]):
        print(f"    fallback: {count} x {reason}")
    # How far each planned demonstration's search over the candidates went.
    searched: dict[str, int] = defaultdict(int)
    for r in rows:
        plan = r.plan if isinstance(r.plan, dict) else json.loads(r.plan or "null")
        if r.status == "planned" and plan:
            solved = len(plan.get("solved") or [])
            stopped = plan.get("stopped") or "all screened"
            searched[f"{solved} solved ({stopped})"] += 1
    for what, count in sorted(searched.items()):
        print(f"    planned: {count} x {what}")
    return problems


class ProcessWatch:
    """The server's processes: the largest resident set size of each, sampled every 0.5 s,
    and the CPU time they used (what the load cost the server, whatever else runs)."""

    def __init__(self, pid: int, children: bool = False) -> None:
        """``pid``'s process group, or with ``children`` the process and its children
        (PostgreSQL's backends, which do not share the postmaster's group)."""
        self.pid = pid
        self.children = children
        self.group = os.getpgid(pid)
        self.peak_kib: dict[int, int] = {}
        self.split_start = self.cpu_split()
        self.cpu_start = sum(self.split_start)
        self.cpu_used = 0.0
        self.split_used = (0.0, 0.0)
        self._task: asyncio.Task[None] | None = None

    def _stat(self, entry: Path) -> list[str] | None:
        """The process's /proc stat fields after its name, if it is one of the watched."""
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            if self.children:
                mine = int(entry.name) == self.pid or int(fields[1]) == self.pid
            else:
                mine = os.getpgid(int(entry.name)) == self.group
        except (OSError, ProcessLookupError):
            return None
        return fields if mine else None

    def cpu_split(self) -> tuple[float, float]:
        """User and system CPU seconds so far (the system part is mostly the sockets)."""
        ticks = os.sysconf("SC_CLK_TCK")
        user = system = 0.0
        for entry in Path("/proc").iterdir():
            if entry.name.isdigit() and (fields := self._stat(entry)) is not None:
                user += int(fields[11]) / ticks
                system += int(fields[12]) / ticks
        return user, system

    def cpu_seconds(self) -> float:
        return sum(self.cpu_split())

    def sample(self) -> None:
        for entry in Path("/proc").iterdir():
            if not entry.name.isdigit() or self._stat(entry) is None:
                continue
            try:
                status = (entry / "status").read_text()
            except OSError:
                continue
            for line in status.splitlines():
                if line.startswith("VmRSS:"):
                    kib = int(line.split()[1])
                    pid = int(entry.name)
                    self.peak_kib[pid] = max(self.peak_kib.get(pid, 0), kib)

    async def _loop(self) -> None:
        while True:
            self.sample()
            await asyncio.sleep(0.5)

    def start(self) -> None:
        self._task = asyncio.get_running_loop().create_task(self._loop())

    def stop(self) -> None:
        if self._task:
            self._task.cancel()


def report(stats: Stats, seconds: float, label: str) -> None:
    total = sum(len(v) for v in stats.latencies.values())
    print(f"\n{label}: {stats.completed} completed, {stats.failed_bots} failed, {seconds:.1f} s")
    print(
        f"  throughput: {stats.completed / seconds:.2f} completed/s, "
        f"{total / seconds:.0f} requests/s"
    )
    print(f"  errors: {sum(stats.errors.values())} {dict(stats.errors) if stats.errors else ''}")
    for sample in stats.error_samples:
        print(f"    e.g. {sample}")
    print(f"  {'endpoint':<26} {'n':>7} {'p50 ms':>8} {'p95 ms':>8} {'p99 ms':>8} {'max ms':>8}")
    every: list[float] = []
    for name in sorted(stats.latencies):
        values = np.array(stats.latencies[name]) * 1000
        every.extend(values)
        p50, p95, p99 = np.percentile(values, [50, 95, 99])
        print(
            f"  {name:<26} {len(values):>7} {p50:>8.1f} {p95:>8.1f} {p99:>8.1f} "
            f"{values.max():>8.1f}"
        )
    if every:
        p50, p95, p99 = np.percentile(every, [50, 95, 99])
        print(f"  {'all':<26} {len(every):>7} {p50:>8.1f} {p95:>8.1f} {p99:>8.1f}")


def adaptive_env(args: argparse.Namespace, var_dir: Path) -> dict[str, str]:
    """The server's settings for ``--adaptive``: a study config of that one condition."""
    if not args.adaptive:
        return {}
    from app.services.study.study_config import DEFAULT_STUDY_CONFIG

    config = json.loads(DEFAULT_STUDY_CONFIG.read_text())
    config["conditions"] = ["adaptive"]
    path = var_dir / "study_config.json"
    path.write_text(json.dumps(config))
    env = {"CALIB_STUDY_CONFIG": str(path)}
    if args.adaptive_config:
        env["CALIB_ADAPTIVE_CONFIG"] = str(args.adaptive_config.resolve())
    if args.adaptive_budget:
        env["CALIB_ADAPTIVE_BUDGET_S"] = str(args.adaptive_budget)
    if args.adaptive_workers:
        env["CALIB_ADAPTIVE_WORKERS"] = str(args.adaptive_workers)
    return env


def start_study_server(
    args: argparse.Namespace, prefix: str, timeout: float
) -> tuple[LiveServer, PostgresServer | None, str]:
    """A server of its own (``python -m app serve``) on a fresh database: a SQLite file, or
    with ``args.database == "postgresql"`` a throwaway PostgreSQL server; ``args`` gives
    the workers, the stimuli and the adaptive settings. Returns the started server, the
    PostgreSQL server (or None) and the database URL."""
    var_dir = Path(tempfile.mkdtemp(prefix=prefix))
    postgres: PostgresServer | None = None
    if args.database == "postgresql":
        postgres = start_server()
        database_url = postgres.create_database()
    else:
        database_url = f"sqlite:///{(var_dir / 'calib.sqlite3').as_posix()}"
    server = LiveServer(
        var_dir=var_dir,
        workers=args.workers,
        env={
            "CALIB_DATABASE_URL": database_url,
            "CALIB_STIMULI": str(args.stimuli),
            # Bots report each demo at once; the view clock is for real participants.
            "CALIB_VIEW_CLOCK": "off",
            **adaptive_env(args, var_dir),
        },
    )
    server.start(timeout=timeout)
    return server, postgres, database_url


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("load", choices=["paced", "saturated", "burst"])
    parser.add_argument("--participants", type=int, default=None)
    parser.add_argument("--concurrency", type=int, default=200)
    parser.add_argument("--database", choices=["sqlite", "postgresql"], default="sqlite")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument(
        "--stimuli",
        type=Path,
        default=ROOT / "var" / "stimuli.json",
        help="bundle to serve (generated if missing)",
    )
    parser.add_argument("--url", help="a running server instead of starting one")
    parser.add_argument("--database-url", help="with --url: its database, for the checks")
    parser.add_argument(
        "--adaptive", type=int, default=0, help="N adaptive participants (section 9)"
    )
    parser.add_argument("--adaptive-config", type=Path, help="the live planner's config")
    parser.add_argument("--adaptive-budget", type=float, help="seconds per planned demo")
    parser.add_argument("--adaptive-workers", type=int, help="solver processes per worker")
    args = parser.parse_args()
    n = args.participants or (200 if args.load == "burst" else 1000)
    if args.adaptive:
        n = args.participants or args.adaptive
        args.concurrency = min(args.concurrency, args.adaptive)

    print("command: python benchmarks/load.py " + " ".join(shlex.quote(a) for a in sys.argv[1:]))
    postgres: PostgresServer | None = None
    server: LiveServer | None = None
    if args.url:
        base_url, database_url = args.url, args.database_url
    else:
        server, postgres, database_url = start_study_server(args, "calib-load-", 300)
        base_url = server.base_url
    print(
        f"server: {base_url} ({args.database}, {args.workers} worker(s)); "
        f"{n} participants, {args.concurrency} at a time, load {args.load}"
    )
    prefix = f"load-{args.load}-{int(time.time())}-"

    async def drive() -> tuple[Stats, float, ProcessWatch | None, ProcessWatch | None]:
        watch = ProcessWatch(server.process.pid) if server and server.process else None
        # The PostgreSQL server: the postmaster and its backends.
        db_watch = ProcessWatch(postgres.postmaster_pid(), children=True) if postgres else None
        for w in (watch, db_watch):
            if w:
                w.start()
        try:
            if args.load == "burst":
                stats, seconds = await run_burst(base_url, prefix, n)
            else:
                pause = (0.5, 1.5) if args.load == "paced" else None
                stats, seconds = await run_bots(base_url, prefix, n, args.concurrency, pause)
        finally:
            for w in (watch, db_watch):
                if w:
                    w.stop()
                    user, system = w.cpu_split()
                    w.split_used = (user - w.split_start[0], system - w.split_start[1])
                    w.cpu_used = sum(w.split_used)
        return stats, seconds, watch, db_watch

    try:
        bots_cpu = time.process_time()
        stats, seconds, watch, db_watch = asyncio.run(drive())
        bots_cpu = time.process_time() - bots_cpu
        report(stats, seconds, args.load)
        requests = sum(len(v) for v in stats.latencies.values())
        print(
            f"  bots' CPU (this process): {bots_cpu:.1f} s, "
            f"{1000 * bots_cpu / max(requests, 1):.2f} ms per request"
        )
        if watch and watch.peak_kib:
            peaks = sorted(watch.peak_kib.values(), reverse=True)
            print(f"  server peak RSS per process (MiB): {[round(k / 1024) for k in peaks]}")
            busy = watch.cpu_used / seconds
            print(
                f"  server CPU: {watch.cpu_used:.1f} s in all, "
                f"{1000 * watch.cpu_used / max(requests, 1):.2f} ms per request, "
                f"{watch.cpu_used / max(stats.completed, 1):.3f} s per participant; "
                f"{busy:.2f} cores busy on average, "
                f"{stats.completed / seconds / max(busy, 1e-9):.2f} completed/s per busy core"
            )
            completed = max(stats.completed, 1)
            print(
                f"  server CPU per participant: {1000 * watch.cpu_used / completed:.1f} ms "
                f"({1000 * watch.split_used[0] / completed:.1f} ms user, "
                f"{1000 * watch.split_used[1] / completed:.1f} ms system); "
                f"{requests / completed:.1f} requests a participant"
            )
        if db_watch:
            print(
                f"  database CPU (PostgreSQL): {db_watch.cpu_used:.1f} s in all, "
                f"{db_watch.cpu_used / seconds:.2f} cores busy on average"
            )
        problems: list[str] = []
        if database_url:
            print("database check:")
            problems = check_database(
                database_url,
                prefix,
                full_study=args.load != "burst" and not args.adaptive,
                n_conditions=1 if args.adaptive else 3,
            )
            if args.adaptive:
                problems += report_live_planning(database_url, prefix)
        lost = n - stats.completed
        if lost:
            problems.append(f"{lost} of {n} participants did not finish")
        print("result: " + ("OK" if not problems else "PROBLEMS: " + "; ".join(problems)))
        return 0 if not problems else 1
    finally:
        if server:
            server.stop()
        if postgres:
            postgres.stop()


if __name__ == "__main__":
    raise SystemExit(main())
