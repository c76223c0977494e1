"""Time of ``GET /api/admin/analysis`` on a database of N completed participants.

    python benchmarks/analysis.py --participants 1000 10000 [--repeat 5] [--bundle FILE]

For each N: a fresh SQLite file is migrated, the stimulus bundle stored (the synthetic
test bundle, 36/36/25 query points like the real one, unless ``--bundle`` names a
``planner generate`` output), and N completed live participants written straight into
the tables (bulk inserts: every query point's estimate row, the game's moves, the 4
ratings per robot, demographics) -- the same rows the participant API writes. Then a
real server (``python -m app serve``, 1 worker) answers the endpoint over HTTP, with
the admin Bearer token. Reported: the cold first request (everything read from the
database), then ``--repeat`` times a request after a change to the data (an inclusion
event, so the analysis is recomputed; completed participants' answers come from the
worker's cache) and one with the data unchanged (the memoised analysis). Prints the
figures and the command.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shlex
import statistics
import sys
import tempfile
import time
import uuid
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sqlalchemy import insert, select  # noqa: E402
from sqlalchemy.orm import Session  # noqa: E402

from app.db import build_engine  # noqa: E402
from app.migrate import upgrade  # noqa: E402
from app.models import (  # noqa: E402
    Demographics,
    Estimate,
    GameMove,
    Participant,
    Rating,
    StimulusSet,
)
from app.services.study.stimuli import prepare  # noqa: E402
from app.services.study.study_config import load_study_config  # noqa: E402
from app.vocabulary import CONDITIONS, LIKERT_ITEMS  # noqa: E402
from tests.support.bundle import write_synthetic_bundle  # noqa: E402
from tests.support.server import LiveServer  # noqa: E402

ITEMS = LIKERT_ITEMS
TOKEN = "bench-token-" + "3f9a1c7e5b2d4f60a8c1e3b5d7f9a2c4"


def fill(database_url: str, bundle_path: Path, n: int, seed: int = 0) -> dict[str, int]:
    config = load_study_config(None)
    prepare(database_url, bundle_path, config.data, config.hash)
    rng = np.random.default_rng(seed)
    engine = build_engine(database_url)
    counts = {"participants": 0, "estimates": 0, "moves": 0, "ratings": 0}
    with Session(engine) as session:
        stimulus_set = session.scalars(select(StimulusSet)).one()
        robots = stimulus_set.bundle["robots"]
        now = datetime.now(UTC)
        people = []
        for i in range(n):
            order = list(rng.permutation(["A", "B", "C"]))
            people.append(
                {
                    "public_id": str(uuid.uuid4()),
                    "token_hash": hashlib.sha256(f"bench{i}".encode()).hexdigest(),
                    "worker_id": f"BENCH{i:06d}",
                    "worker_key": f"bench{i:06d}",
                    "assignment_id": f"A{i}",
                    "hit_id": "BENCH",
                    "source": "mturk",
                    "mode": "live",
                    "condition": CONDITIONS[i % 3],
                    "robot_order": order,
                    "step_index": 14,
                    "status": "completed",
                    "excluded": False,
                    "stimulus_set_id": stimulus_set.id,
                    "game_seed": int(rng.integers(0, 2**31)),
                    "consent_at": now - timedelta(minutes=20),
                    "created_at": now - timedelta(minutes=20),
                    "last_seen_at": now,
                    "completed_at": now,
                }
            )
        session.execute(insert(Participant), people)
        ids = session.scalars(select(Participant.id).order_by(Participant.id)).all()
        estimates: list[dict[str, Any]] = []
        moves: list[dict[str, Any]] = []
        ratings: list[dict[str, Any]] = []
        demographics: list[dict[str, Any]] = []
        for k, pid in enumerate(ids):
            skill = {"belief": 0.85, "static": 0.6, "traversal": 0.7}[CONDITIONS[k % 3]]
            for robot, data in robots.items():
                for point in data["query_points"]:
                    right = rng.random() < skill
                    estimates.append(
                        {
                            "participant_id": pid,
                            "robot": robot,
                            "query_index": point["index"],
                            "selected": bool(point["reachable"]) == right,
                        }
                    )
                objects = data["objects"]
                unreachable = [o["id"] for o in objects if not o["reachable"]]
                reachable = [o["id"] for o in objects if o["reachable"]]
                if rng.random() < skill:
                    game = list(zip(unreachable, reachable, strict=False))
                else:
                    game = [(reachable[0], reachable[1])] + [(u, None) for u in unreachable]
                for number, (human, robot_object) in enumerate(game, start=1):
                    moves.append(
                        {
                            "participant_id": pid,
                            "robot": robot,
                            "round": number,
                            "human_object": human,
                            "robot_object": robot_object,
                        }
                    )
                for item in ITEMS:
                    ratings.append(
                        {
                            "participant_id": pid,
                            "robot": robot,
                            "item": item,
                            "value": int(np.clip(round(rng.normal(3 + 3 * skill, 1.2)), 1, 7)),
                        }
                    )
            demographics.append(
                {
                    "participant_id": pid,
                    "age": int(rng.integers(18, 70)),
                    "gender": str(rng.choice(["female", "male", "non-binary"])),
                }
            )
        for model, rows in (
            (Estimate, estimates),
            (GameMove, moves),
            (Rating, ratings),
            (Demographics, demographics),
        ):
            for start in range(0, len(rows), 50_000):
                session.execute(insert(model), rows[start : start + 50_000])
        session.commit()
        counts = {
            "participants": len(ids),
            "estimates": len(estimates),
            "moves": len(moves),
            "ratings": len(ratings),
        }
    engine.dispose()
    return counts


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process (Linux /proc), in seconds."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def measure(n: int, repeat: int, bundle: Path | None) -> dict[str, Any]:
    work = Path(tempfile.mkdtemp(prefix=f"calib-bench-analysis-{n}-"))
    bundle_path = bundle or write_synthetic_bundle(work / "stimuli.json")
    database_url = f"sqlite:///{(work / 'calib.sqlite3').as_posix()}"
    upgrade(database_url)
    started = time.perf_counter()
    counts = fill(database_url, bundle_path, n)
    fill_s = time.perf_counter() - started
    server = LiveServer(
        var_dir=work,
        env={
            "CALIB_DATABASE_URL": database_url,
            "CALIB_STIMULI": str(bundle_path),
            "CALIB_ADMIN_TOKEN": TOKEN,
        },
    )
    server.start()
    try:
        headers = {"Authorization": f"Bearer {TOKEN}"}
        url = f"{server.base_url}/api/admin/analysis"
        with httpx.Client(timeout=120) as client:
            pid = server.process.pid if server.process else 0
            cpu: list[float] = []

            def timed() -> float:
                c0 = cpu_seconds(pid)
                t0 = time.perf_counter()
                response = client.get(url, headers=headers)
                elapsed = time.perf_counter() - t0
                cpu.append(cpu_seconds(pid) - c0)
                response.raise_for_status()
                return elapsed

            cold = timed()
            some = client.get(
                f"{server.base_url}/api/admin/participants?per_page=1", headers=headers
            ).json()["items"][0]["id"]
            changed, unchanged = [], []
            for k in range(repeat):
                # A change to the data (an exclusion event) makes the server recompute the
                # analysis; its cache of completed participants' answers stays valid.
                client.post(
                    f"{server.base_url}/api/admin/participants/{some}/include",
                    json={"reason": f"benchmark change {k}"},
                    headers=headers,
                ).raise_for_status()
                changed.append(timed())
                unchanged.append(timed())
            body = client.get(url, headers=headers).json()
        assert body["n_participants"] == n, body["n_participants"]
    finally:
        server.stop()
    return {
        "participants": n,
        "observations": body["n_observations"],
        "rows": counts,
        "fill_s": round(fill_s, 1),
        "cold_s": round(cold, 3),
        "after_change_median_s": round(statistics.median(changed), 3),
        "after_change_max_s": round(max(changed), 3),
        "unchanged_median_s": round(statistics.median(unchanged), 3),
        # The server's own CPU time per request: what the wall times would be on an idle
        # machine (the 2 cores are often shared with other work).
        "cold_cpu_s": round(cpu[0], 3),
        "after_change_cpu_median_s": round(statistics.median(cpu[1::2]), 3),
        "iou_kruskal_H": body["tests"]["iou"]["kruskal"]["H"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--participants", type=int, nargs="+", default=[1000, 10000])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--bundle", type=Path, default=None)
    args = parser.parse_args()
    print("command: python " + " ".join(shlex.quote(a) for a in sys.argv))
    print(f"load average before: {os.getloadavg()[0]:.2f} (1 min), {os.cpu_count()} cores")
    results = []
    for n in args.participants:
        result = measure(n, args.repeat, args.bundle)
        results.append(result)
        print(
            f"{n:>6} participants ({result['observations']} observations, "
            f"{result['rows']['estimates']} estimate rows): GET /api/admin/analysis "
            f"cold (first request of the process) {result['cold_s']:.3f} s; after a data "
            f"change median {result['after_change_median_s']:.3f} s, max "
            f"{result['after_change_max_s']:.3f} s over {args.repeat}; unchanged data "
            f"median {result['unchanged_median_s']:.3f} s (SQLite, 1 worker; filling "
            f"took {result['fill_s']} s); server CPU per request: cold "
            f"{result['cold_cpu_s']:.3f} s, after a change "
            f"{result['after_change_cpu_median_s']:.3f} s",
            flush=True,
        )
        print(f"  load average after: {os.getloadavg()[0]:.2f}", flush=True)
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
