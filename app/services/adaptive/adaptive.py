"""The adaptive condition on the server (docs/protocol.md, section 9): each demonstration
after the first is planned live, when the probe before it is answered, from the belief
model fitted to the participant's own probes.

Planning runs in a process pool of warm solvers (:mod:`app.services.adaptive.live_planner`), off
the event loop, with a time budget (``CALIB_ADAPTIVE_BUDGET_S``, 1 s by default). Every
demonstration is a ``planned_demo`` row, inserted as ``pending`` in the transaction that
stores the probe, and resolved to ``planned`` (the checked demonstration, stored with
the belief it came from) or ``fallback`` (the bundle's belief demonstration t is served;
the row says why). A row left pending by a crash or a restart is planned again by the
next request that reads it, once it is older than the budget and a grace; a reader that
finds it pending and fresh waits for whoever is planning it. So no participant is ever
without a demonstration.

None of this runs for the other conditions: the participant API calls in here only for
participants with probe steps.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import logging
import multiprocessing
import os
import threading
import time
from collections.abc import Callable, Collection, Mapping, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

from sqlalchemy import Connection
from sqlalchemy.exc import IntegrityError

from app.config import Settings
from app.db import connection_write_transaction
from app.services.adaptive import live_planner
from app.services.participant.participant_state import ParticipantState
from app.services.participant.participant_store import ParticipantStore
from app.services.study.stimuli import RobotView
from app.vocabulary import ADAPTIVE
from planner import PlannerError
from planner.config import Config, from_dict, load_config
from planner.live import LiveSettings
from planner.robot import robot_names
from planner.stimuli import Bundle, BundleError, Demo

log = logging.getLogger("calib.adaptive")

# A pending row older than the budget and this is taken over by the next reader.
GRACE_S = 2.0
POLL_S = 0.05


# -- the live planner's config ---------------------------------------------------------------


@dataclass(frozen=True)
class LiveConfig:
    """What a robot is planned with: its config (overrides applied) and its hash, or why
    it cannot be planned live."""

    robot: str
    config: dict[str, Any] | None
    hash: str
    problem: str | None = None


def live_config(settings: Settings, robot: RobotView, bundle: Bundle) -> LiveConfig:
    """The planner config of ``robot``: ``CALIB_ADAPTIVE_CONFIG`` if set, else the bundle's
    own hyperparameters (its config as generated). Read each time: :meth:`Planning.config`
    keeps it for the app."""
    source = str(settings.adaptive_config or "")
    try:
        base: Config = (
            load_config(settings.adaptive_config) if source else from_dict(bundle.hyperparameters)
        )
        if robot.name not in base.robots or robot.name not in robot_names():
            found = LiveConfig(robot.name, None, "", f"no live planner for robot {robot.name}")
        else:
            cfg = base.for_robot(robot.name)
            found = LiveConfig(robot.name, cfg.to_dict(), cfg.hash())
    except (PlannerError, OSError, ValueError) as exc:
        found = LiveConfig(robot.name, None, "", f"the planner config cannot be used: {exc}")
    return found


def live_settings(settings: Settings) -> LiveSettings:
    """The live planner's settings: its own defaults (the simulation's too), with what the
    server's settings set (``CALIB_ADAPTIVE_CANDIDATES``)."""
    if settings.adaptive_candidates is None:
        return LiveSettings()
    return LiveSettings(candidates=settings.adaptive_candidates)


# -- the pool ----------------------------------------------------------------------------


class _Pool:
    def __init__(self) -> None:
        self.executor: concurrent.futures.ProcessPoolExecutor | None = None
        self.key: tuple[Any, ...] | None = None
        self.lock = threading.Lock()
        # What each process builds when it starts (kept for a pool started again after
        # one of its processes died) and the barrier its processes meet at once warm.
        self.warm: list[tuple[str, dict[str, Any]]] = []
        self.barrier: Any = None

    def get(
        self, settings: Settings, warm: Sequence[tuple[str, dict[str, Any]]] | None = None
    ) -> concurrent.futures.ProcessPoolExecutor:
        key = (settings.adaptive_workers, str(settings.var_dir))
        with self.lock:
            if warm is not None:
                self.warm = list(warm)
            if self.executor is None or self.key != key:
                if self.executor is not None:
                    self.executor.shutdown(wait=False, cancel_futures=True)
                cache = settings.resolved_cache_dir
                context = multiprocessing.get_context("forkserver")
                self.barrier = context.Barrier(settings.adaptive_workers)
                self.executor = concurrent.futures.ProcessPoolExecutor(
                    max_workers=settings.adaptive_workers,
                    mp_context=context,
                    initializer=live_planner.initialize,
                    initargs=(
                        str(cache),
                        self.warm,
                        self.barrier,
                        settings.adaptive_compile,
                        os.getpid(),
                    ),
                )
                self.key = key
            return self.executor

    def reset(self) -> None:
        """Stop the pool and its processes now: the queued jobs are cancelled, and a
        process busy with a solve or still warming is terminated (killed after a grace
        period) rather than left to finish on its own."""
        with self.lock:
            executor, self.executor = self.executor, None
            self.key = None
            self.barrier = None
        if executor is None:
            return
        # (The executor keeps its processes in ``_processes``; it has no public way to
        # stop a process that is busy.)
        processes = list((getattr(executor, "_processes", None) or {}).values())
        executor.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            with contextlib.suppress(Exception):
                process.terminate()
        deadline = time.monotonic() + STOP_GRACE_S
        for process in processes:
            with contextlib.suppress(Exception):
                process.join(max(0.0, deadline - time.monotonic()))
                if process.is_alive():
                    process.kill()
                    process.join(1.0)


class Planning:
    """The adaptive condition's state in one app (its runtime's ``planning``): the pool of
    solver processes, the plans under way in this process, the threads of the plans'
    reads and writes, and each robot's planner config. Made with the app, stopped at its
    end (:func:`stop`)."""

    def __init__(self) -> None:
        self.pool = _Pool()
        self.inflight: dict[tuple[int, str, int], asyncio.Future[None]] = {}
        # A plan's own reads and writes (the job: the participant's demonstrations and
        # probes; the result: the demonstration and its checks, some tens of kB of JSON)
        # run in these threads, two at a time, not on the event loop: a burst of probes,
        # each with its plan's work queued at once, would otherwise hold the loop for every
        # other participant's request meanwhile (benchmarks/probe_burst.py).
        self.io = concurrent.futures.ThreadPoolExecutor(max_workers=2, thread_name_prefix="plan-io")
        self._configs: dict[tuple[str, str, str], LiveConfig] = {}

    def config(self, settings: Settings, robot: RobotView, bundle: Bundle) -> LiveConfig:
        """:func:`live_config`, read once per robot, config and bundle."""
        key = (robot.name, str(settings.adaptive_config or ""), bundle.content_hash)
        found = self._configs.get(key)
        if found is None:
            found = self._configs[key] = live_config(settings, robot, bundle)
        return found

    async def off_loop(self, fn: Callable[..., Any], *args: Any) -> Any:
        """``fn(*args)`` in the plan threads: a probe's own write (its answer and the
        pending row) and a plan's reads and writes, so that a burst of probes waits there,
        not on the event loop that every other participant's request needs."""
        return await asyncio.get_running_loop().run_in_executor(self.io, fn, *args)

    def close(self) -> None:
        self.pool.reset()
        self.io.shutdown(wait=False, cancel_futures=True)


# How long the server's start waits for its solver processes to be warm.
WARM_TIMEOUT_S = 600.0
# How long a solver process is given to end on SIGTERM before it is killed.
STOP_GRACE_S = 3.0


def start(
    planning: Planning, settings: Settings, robots: Sequence[RobotView], bundle: Bundle
) -> list[concurrent.futures.Future[int]]:
    """Start the pool, each process building every robot's planner (at the server's start,
    when the study runs the adaptive condition). Returns one future per process, done
    when all of them are warm (:func:`wait_warm`)."""
    warm = []
    for robot in robots:
        cfg = planning.config(settings, robot, bundle)
        if cfg.config is not None:
            warm.append((robot.name, cfg.config))
    executor = planning.pool.get(settings, warm)
    # A pool starts its processes on submit; each waits at the barrier once warm, so
    # these jobs land one in each process.
    return [
        executor.submit(live_planner.ready, WARM_TIMEOUT_S)
        for _ in range(settings.adaptive_workers)
    ]


async def wait_warm(
    futures: Sequence[concurrent.futures.Future[int]], stopping: asyncio.Event | None = None
) -> set[int]:
    """Wait for the pool's processes to be warm: the server takes no participant before,
    so that none gets the fallback because the solvers were still being built. Returns
    the process ids that reported warm (none when it timed out or failed). When
    ``stopping`` is set meanwhile (the server was told to stop), it returns at once with
    none, and the server's shutdown stops the pool."""
    if not futures:
        return set()
    t0 = time.perf_counter()
    log.info("building the live planners in %d solver processes", len(futures))
    warm = asyncio.ensure_future(asyncio.gather(*(asyncio.wrap_future(f) for f in futures)))
    waits: set[asyncio.Future[Any]] = {warm}
    if stopping is not None:
        waits.add(asyncio.ensure_future(stopping.wait()))
    done, _ = await asyncio.wait(waits, timeout=WARM_TIMEOUT_S, return_when="FIRST_COMPLETED")
    for other in waits - {warm}:
        other.cancel()
    if warm not in done:
        warm.cancel()
        with contextlib.suppress(BaseException):  # (its cancellation, retrieved)
            await warm
        if stopping is not None and stopping.is_set():
            log.info("stopping during the live planners' warm-up")
        else:
            log.error(
                "the live planners were not ready in %.0f s; serving, with fallbacks meanwhile",
                WARM_TIMEOUT_S,
            )
        return set()
    try:
        pids = warm.result()
    except Exception:  # noqa: BLE001 - the server serves anyway; plans fall back meanwhile
        log.exception("the live planners were not ready; serving, with fallbacks meanwhile")
        return set()
    log.info("live planners ready in %.1f s", time.perf_counter() - t0)
    return set(pids)


def stop(planning: Planning) -> None:
    """The server's end: the pool's processes, then the forkserver and the resource
    tracker that the pool started (each is started again if a pool is made later, as in
    tests that make several apps in one process)."""
    planning.close()
    from multiprocessing import forkserver, resource_tracker

    # (Private, present since Python 3.8; each is stopped only by the process that started
    # it: a server worker spawned by uvicorn's supervisor shares the supervisor's tracker.)
    server: Any = forkserver._forkserver
    tracker: Any = resource_tracker._resource_tracker
    for helper, pid in ((server, "_forkserver_pid"), (tracker, "_pid")):
        if getattr(helper, pid, None) is not None:
            with contextlib.suppress(Exception):
                helper._stop()


# -- the stored demonstrations ----------------------------------------------------------------


def _planned_demo(row: Any) -> Demo | None:
    if row is not None and row.status == "planned" and row.demo:
        try:
            return Demo.from_json(row.demo, f"planned demo {row.demo_index}")
        except BundleError:
            log.exception("a stored planned demo cannot be read; serving the fallback")
    return None


def demos_shown(belief: Sequence[Demo], rows: Mapping[int, Any]) -> list[Demo]:
    """An adaptive participant's T demonstrations of a robot, from the bundle's ``belief``
    demonstrations and the participant's ``planned_demo`` rows by demonstration index:
    the planned ones where planned, the bundle's belief demonstrations elsewhere (the
    first, the fallbacks, and those not reached yet)."""
    return [belief[0], *(_planned_demo(rows.get(t)) or belief[t] for t in range(1, len(belief)))]


def demos(db: Connection, participant: ParticipantState, robot: RobotView) -> list[Demo]:
    """The participant's T demonstrations of ``robot``: for the adaptive condition
    :func:`demos_shown`; the condition's own otherwise (traversal: the participant's
    draw)."""
    if participant.condition != ADAPTIVE:
        return list(robot.stimuli.demos(participant.condition, participant.draw(robot.name)))
    rows = ParticipantStore(db).planned_demos(participant.id, robot.name)
    return demos_shown(robot.stimuli.demos("belief"), rows)


def probes_of(db: Connection, participant: ParticipantState, robot: str) -> dict[int, set[int]]:
    """Each stored probe's selected query points, by probe number."""
    return ParticipantStore(db).probes(participant.id, robot)


# -- planning -----------------------------------------------------------------------------


def pending_row(participant_id: int, robot: str, demo_index: int, now: datetime) -> dict[str, Any]:
    return dict(
        participant_id=participant_id,
        robot=robot,
        demo_index=demo_index,
        status="pending",
        fallback=False,
        config_hash="",
        attempts=1,
        created_at=now,
    )


def _job(
    db: Connection,
    participant: ParticipantState,
    robot: RobotView,
    t: int,
    cfg: LiveConfig,
    settings: Settings,
    asked: float,
) -> dict[str, Any]:
    every = demos(db, participant, robot)
    belief = list(robot.stimuli.demos("belief"))
    return job_for(
        robot.name,
        cfg.config,
        shown=every[:t],
        probes=probes_of(db, participant, robot.name),
        points=[[p.x, p.y] for p in robot.stimuli.query_points],
        planned=belief[t] if t < len(belief) else None,
        settings=live_settings(settings),
        deadline=asked + settings.adaptive_budget_s,
        search_until=asked + settings.adaptive_search_s,
    )


def job_for(
    robot: str,
    config: dict[str, Any] | None,
    shown: Sequence[Demo],
    probes: Mapping[int, Collection[int]],
    points: Sequence[Sequence[float]],
    planned: Demo | None,
    settings: LiveSettings,
    deadline: float,
    search_until: float,
) -> dict[str, Any]:
    """The solver process's job for the demonstration after ``shown``: plain data only.
    ``probes``: each probe's selected query points by probe number (probe k is answered
    after demonstrations 0..k-1); ``planned``: the pre-planned belief demonstration of
    this step (the fallback, a candidate of the plan); ``deadline`` and ``search_until``:
    wall-clock times (the solver process compares them with its own clock)."""
    t = len(shown)
    n = len(points)
    return {
        "robot": robot,
        "config": config,
        "paths": [d.ee for d in shown],
        "shown": [(d.start_q, d.target) for d in shown],
        "points": [list(p) for p in points],
        "probes": [
            {"seen": k, "answers": [i in chosen for i in range(n)]}
            for k, chosen in sorted(probes.items())
            if k <= t
        ],
        "planned": None
        if planned is None
        else {
            "ee": planned.ee,
            "q": planned.q,
            "start_q": planned.start_q,
            "target": planned.target,
        },
        "settings": settings.to_dict(),
        "deadline": deadline,
        "search_until": search_until,
    }


def _finish(
    db: Connection,
    participant: ParticipantState,
    robot: str,
    t: int,
    result: dict[str, Any],
    cfg: LiveConfig,
    seconds: float,
) -> None:
    """Resolve the pending row with ``result`` (the first resolution wins)."""
    ok = bool(result.get("ok"))
    values: dict[str, Any] = dict(
        status="planned" if ok else "fallback",
        fallback=not ok,
        reason=None if ok else str(result.get("reason", "failed"))[:2000],
        belief=result.get("belief"),
        plan=result.get("plan"),
        solver_status=(result.get("solver") or {}).get("status"),
        seconds=seconds,
        solver_seconds=result.get("solver_seconds"),
        config_hash=cfg.hash,
        checks=result.get("checks"),
        demo=result.get("demo") if ok else None,
        planned_at=datetime.now(UTC),
    )
    with connection_write_transaction(db):
        ParticipantStore(db).resolve_planned(participant.id, robot, t, values)
    if not ok:
        log.warning(
            "adaptive demo %s of robot %s for participant %s fell back: %s",
            t,
            robot,
            participant.public_id,
            values["reason"],
        )


# Opens a connection of the participant API's engine (``engine.connect``). The planning
# below holds none while it awaits the solver or another request's plan: a connection is
# taken for each step that reads or writes and given back before the next wait, so that
# participants waiting for their plans do not use up a worker's pool.
Connect = Callable[[], AbstractContextManager[Connection]]


async def _plan(
    planning: Planning,
    connect: Connect,
    participant: ParticipantState,
    robot: RobotView,
    t: int,
    settings: Settings,
    bundle: Bundle,
) -> None:
    started = time.perf_counter()
    budget = settings.adaptive_budget_s
    asked = time.time()
    cfg = planning.config(settings, robot, bundle)
    if cfg.config is None:
        result: dict[str, Any] = {"ok": False, "reason": cfg.problem}
    else:

        def build() -> dict[str, Any]:
            with connect() as db:
                return _job(db, participant, robot, t, cfg, settings, asked)

        loop = asyncio.get_running_loop()
        job = await planning.off_loop(build)
        future = None
        try:
            executor = planning.pool.get(settings)
            future = loop.run_in_executor(executor, live_planner.plan, job)
            remaining = max(0.0, budget - (time.perf_counter() - started))
            result = await asyncio.wait_for(future, remaining)
        except TimeoutError:
            result = {"ok": False, "reason": f"no answer within the budget of {budget:g} s"}
        except concurrent.futures.process.BrokenProcessPool:
            planning.pool.reset()
            result = {"ok": False, "reason": "the solver pool broke; restarted"}
        except Exception as exc:  # noqa: BLE001 - any failure falls back, and says why
            log.exception("live planning failed")
            result = {"ok": False, "reason": f"{type(exc).__name__}: {exc}"}
    seconds = time.perf_counter() - started

    def store() -> None:
        with connect() as db:
            _finish(db, participant, robot.name, t, result, cfg, seconds)

    await planning.off_loop(store)


async def plan_now(
    planning: Planning,
    connect: Connect,
    participant: ParticipantState,
    robot: RobotView,
    t: int,
    settings: Settings,
    bundle: Bundle,
) -> None:
    """Plan demonstration t (its pending row stored), once per process at a time."""
    key = (participant.id, robot.name, t)
    running = planning.inflight.get(key)
    if running is not None:
        await asyncio.shield(running)
        return
    done: asyncio.Future[None] = asyncio.get_running_loop().create_future()
    planning.inflight[key] = done
    try:
        await _plan(planning, connect, participant, robot, t, settings, bundle)
    finally:
        del planning.inflight[key]
        done.set_result(None)


def _read(db: Connection, participant: ParticipantState, robot: str, t: int) -> Any:
    return ParticipantStore(db).planned_demo(participant.id, robot, t)


async def ensure(
    planning: Planning,
    connect: Connect,
    participant: ParticipantState,
    robot: RobotView,
    upto: int,
    settings: Settings,
    bundle: Bundle,
    mine: int | None = None,
) -> None:
    """Every demonstration 1..upto-1 resolved (planned or fallen back): a missing row is
    inserted and planned, a pending one left by a crash planned again, a pending one
    another request is planning waited for (up to the budget and a grace). ``mine``: the
    demonstration whose pending row this request stored (with the probe): planned here."""
    stale_after = timedelta(seconds=settings.adaptive_budget_s + GRACE_S)
    for t in range(1, upto):
        while True:
            with connect() as db:
                row = _read(db, participant, robot.name, t)
                now = datetime.now(UTC)
                if row is None:
                    try:
                        with connection_write_transaction(db):
                            ParticipantStore(db).insert(
                                "planned_demo", pending_row(participant.id, robot.name, t, now)
                            )
                    except IntegrityError:
                        continue  # another request inserted it: read it again
                    plan = True
                elif row.status != "pending":
                    break
                elif t == mine or (participant.id, robot.name, t) in planning.inflight:
                    mine = None
                    plan = True
                elif now - row.created_at > stale_after:
                    with connection_write_transaction(db):
                        ParticipantStore(db).retake_planned(row.id, now)
                    plan = True
                else:
                    plan = False
            if plan:
                await plan_now(planning, connect, participant, robot, t, settings, bundle)
            else:
                await asyncio.sleep(POLL_S)
