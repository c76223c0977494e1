"""Pilot runs: simulated participants (:mod:`app.services.analysis.simulated`) taking the whole
study through the participant API, so the researcher sees the pipeline and the analysis
before launching.

:func:`run_http_pilot` drives the real HTTP API (or the app in process, through FastAPI's
test client, which is an HTTP client too) in mode ``debug``, so the data never mixes with
live data; a production server grants that mode only with a signed debug link.
:class:`PilotRuns` runs one pilot at a time in the background for the dashboard.
"""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import httpx
import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import write_transaction
from app.models import Event
from app.participant_client import ApiError, Identity, drive, take_study
from app.services.analysis.simulated import PilotModel, PilotPolicy, Response, model_from_bundle
from app.services.participant.debug_links import make_debug_token
from planner.stimuli import Bundle

__all__ = [
    "RUNS",
    "PilotModel",
    "PilotRuns",
    "model_from_bundle",
    "run_http_pilot",
    "start_pilot",
]


def run_participant(
    client: httpx.Client,
    rng: np.random.Generator,
    model: PilotModel,
    label: str = "pilot",
    debug_link: str | None = None,
) -> dict[str, Any]:
    """One simulated participant through the participant API in mode debug."""
    worker = f"{label}-{uuid.uuid4().hex[:12]}"
    identity = Identity(
        worker_id=worker,
        assignment_id=f"{worker}-a",
        hit_id=label,
        source="direct",
        mode="debug",
        extra={"debug_link": debug_link} if debug_link else {},
    )
    walk = drive(take_study(identity, PilotPolicy(model, rng)), client)
    assert walk.completion is not None
    return {
        "participant_id": walk.session["participant_id"],
        "condition": walk.session["condition"],
        **walk.completion,
    }


def run_http_pilot(
    base_url: str,
    n: int,
    seed: int | None = None,
    model: PilotModel | None = None,
    progress: Callable[[int, int], None] | None = None,
    client: httpx.Client | None = None,
    debug_link: str | None = None,
) -> dict[str, Any]:
    """``n`` simulated participants through the HTTP API at ``base_url``, in mode debug."""
    model = model or PilotModel()
    rng = np.random.default_rng(seed)
    started = time.perf_counter()
    done: list[dict[str, Any]] = []
    errors: list[str] = []
    own = client is None
    http = client or httpx.Client(base_url=base_url, timeout=30.0)
    try:
        for i in range(n):
            try:
                done.append(run_participant(http, rng, model, debug_link=debug_link))
            except (ApiError, RuntimeError, httpx.HTTPError, KeyError, ValueError) as exc:
                errors.append(str(exc))
            if progress:
                progress(i + 1, n)
    finally:
        if own:
            http.close()
    return {
        "requested": n,
        "completed": len(done),
        "errors": errors[:20],
        "n_errors": len(errors),
        "seconds": time.perf_counter() - started,
        "seed": seed,
    }


class PilotRuns:
    """At most one pilot at a time, run in a background thread of the worker that was asked.

    Its state is a row of the ``event`` table (kind ``pilot_run``, no participant), so any
    worker, and any replica, answers the dashboard's status requests alike. A run whose
    worker died stops counting as running once it has made no progress for
    ``STALE_AFTER_S``.
    """

    KIND = "pilot_run"
    STALE_AFTER_S = 300.0

    def status(self, session: Session) -> dict[str, Any]:
        row = self._latest(session)
        session.commit()
        if row is None:
            return {"running": False}
        state = dict(row.data)
        if state.get("running") and time.time() - state.get("updated_at", 0) > self.STALE_AFTER_S:
            return {"running": False, "last": {**state, "stale": True}}
        return state

    def _latest(self, session: Session) -> Event | None:
        return session.scalars(
            select(Event)
            .where(Event.kind == self.KIND, Event.participant_id.is_(None))
            .order_by(Event.id.desc())
            .limit(1)
        ).first()

    def start(
        self,
        sessionmaker: Callable[[], Session],
        base_url: str,
        n: int,
        seed: int | None,
        model: PilotModel | None = None,
        debug_link: str | None = None,
    ) -> bool:
        now = time.time()
        with sessionmaker() as session:
            if self.status(session).get("running"):
                return False
            with write_transaction(session):
                # Checked again under the write lock: two clicks start one run.
                latest = self._latest(session)
                if (
                    latest is not None
                    and latest.data.get("running")
                    and now - latest.data.get("updated_at", 0) <= self.STALE_AFTER_S
                ):
                    return False
                state = {"running": True, "done": 0, "requested": n, "started_at": now}
                event = Event(kind=self.KIND, data={**state, "updated_at": now})
                session.add(event)
            run_id = event.id

        def save(data: dict[str, Any]) -> None:
            with sessionmaker() as session, write_transaction(session):
                row = session.get(Event, run_id)
                if row is not None:
                    row.data = {**data, "updated_at": time.time()}

        def progress(i: int, total: int) -> None:
            save({**state, "done": i})

        def work() -> None:
            try:
                result = run_http_pilot(
                    base_url, n, seed, model=model, progress=progress, debug_link=debug_link
                )
            except Exception as exc:  # the thread must report, never die silently
                result = {"requested": n, "completed": 0, "errors": [repr(exc)], "n_errors": 1}
            save({"running": False, "last": result})

        threading.Thread(target=work, name="calib-pilot", daemon=True).start()
        return True


RUNS = PilotRuns()


def start_pilot(
    sessionmaker: Callable[[], Session],
    base_url: str,
    bundle: Bundle | None,
    n: int,
    seed: int | None,
    secret_key: str,
    response: Response = "threshold",
) -> bool:
    """Start a pilot of ``n`` simulated participants against the server at ``base_url``,
    planned for the humans the bundle was planned for and reading their estimates as
    ``response`` says, with a debug link signed by the server's own key (so it runs on a
    production server too). False if one is running."""
    link = make_debug_token(secret_key, 24)
    model = replace(model_from_bundle(bundle), response=response)
    return RUNS.start(sessionmaker, base_url, n, seed, model, debug_link=link)
