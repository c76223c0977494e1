"""Many participants arriving at once at the real server (``python -m app serve``)."""

from __future__ import annotations

import threading
from collections import Counter
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import pytest

from tests.support.server import LiveServer

ARRIVALS = 60


@pytest.fixture
def two_worker_server(
    database_url: str, tmp_path: Path, stimulus_bundle: Path
) -> Iterator[LiveServer]:
    """The real server with two workers, on SQLite and on PostgreSQL."""
    server = LiveServer(
        var_dir=tmp_path / "burst-var",
        env={"CALIB_STIMULI": str(stimulus_bundle), "CALIB_DATABASE_URL": database_url},
        workers=2,
    )
    server.start()
    yield server
    server.stop()


def _burst(base_url: str, workers: list[str], assignment: str = "A") -> list[httpx.Response]:
    barrier = threading.Barrier(len(workers))

    def arrive(worker: str) -> httpx.Response:
        with httpx.Client(base_url=base_url, timeout=60) as client:
            barrier.wait()
            return client.post(
                "/api/sessions",
                json={
                    "worker_id": worker,
                    "assignment_id": f"{assignment}-{worker}",
                    "hit_id": "H",
                    "source": "mturk",
                    "mode": "live",
                    "consent": True,
                },
            )

    with ThreadPoolExecutor(len(workers)) as pool:
        return list(pool.map(arrive, workers))


def test_simultaneous_arrivals_are_balanced(two_worker_server: LiveServer) -> None:
    responses = _burst(two_worker_server.base_url, [f"burst{i}" for i in range(ARRIVALS)])
    assert [r.status_code for r in responses] == [201] * ARRIVALS, {
        r.status_code: r.text for r in responses if r.status_code != 201
    }
    counts = Counter(r.json()["condition"] for r in responses)
    assert set(counts) == {"belief", "static", "traversal"}
    assert max(counts.values()) - min(counts.values()) <= 1, counts
    assert len({r.json()["participant_id"] for r in responses}) == ARRIVALS


def test_the_same_worker_arriving_many_times_at_once_gets_one_run(
    two_worker_server: LiveServer,
) -> None:
    responses = _burst(two_worker_server.base_url, ["twin"] * 20)
    statuses = Counter(r.status_code for r in responses)
    assert statuses[201] == 1 and statuses[200] == 19, statuses
    assert len({r.json()["token"] for r in responses}) == 1
