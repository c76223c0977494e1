"""Money is sent once across processes (docs/protocol.md, section 7, "Nothing is sent
twice"): two payout runs in two workers of the real server, two seconds apart, against
slow stand-ins for MTurk (boto3 pointed at it by ``AWS_ENDPOINT_URL_MTURK``) and Prolific
(``CALIB_PROLIFIC_API_URL``) make each call once, and the database records each once as
sent; a server killed in the middle of a call leaves it in progress until its lease
expires, and the run after that asks the platform before it sends the call again."""

from __future__ import annotations

import http.client
import json
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from decimal import Decimal
from pathlib import Path
from typing import Any

import httpx
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import build_engine
from app.models import PayoutCall, StimulusSet
from app.services.recruitment.platforms import MTurk, Platforms
from app.services.review import payouts, review
from tests.app.admin_factory import AUTH, STRONG, add_participant, prolific_approval
from tests.support.mturk import TEST_KEYS, MTurkStandIn, mturk_client
from tests.support.participant import prepared_settings
from tests.support.prolific import ProlificStandIn
from tests.support.server import LiveServer

# As observed: a platform that answers in 3 s, and a second run 2 s after the first.
SLOW_S = 3.0
GAP_S = 2.0


@dataclass
class Seeded:
    database_url: str
    # worker id -> participant's database id
    ids: dict[str, int]


def seed(
    database_url: str,
    var_dir: Path,
    bundle: Path,
    mturk: MTurkStandIn,
    prolific: ProlificStandIn,
    *,
    mturk_workers: dict[str, str],
    prolific_workers: dict[str, str] | None = None,
    approved_on_prolific: dict[str, str] | None = None,
) -> Seeded:
    """A migrated database holding the server's bundle and finished, approved participants
    with their bonus (worker id -> amount): on MTurk, on Prolific, and on Prolific with the
    approval sent by an earlier run (only the bonus left to pay)."""
    prepared_settings(database_url, var_dir, bundle)
    engine = build_engine(database_url)
    ids: dict[str, int] = {}
    try:
        with Session(engine, expire_on_commit=False) as session:
            stimulus_set = session.scalars(select(StimulusSet)).one()
            groups = [
                ("prolific-approved", approved_on_prolific or {}),
                ("mturk", mturk_workers),
                ("prolific", prolific_workers or {}),
            ]
            for kind, workers in groups:
                for worker, amount in workers.items():
                    p = add_participant(session, stimulus_set, worker_id=worker)
                    if kind == "mturk":
                        mturk.assignments[p.assignment_id] = "Submitted"
                    else:
                        p.source, p.assignment_id, p.hit_id = "prolific", f"SUB{worker}", "STUDY1"
                        session.commit()
                        prolific.submissions[p.assignment_id] = "AWAITING REVIEW"
                    review.set_review(session, p.public_id, "approve", None, Decimal(amount))
                    if kind == "prolific-approved":
                        prolific.submissions[p.assignment_id] = "APPROVED"
                        prolific_approval(session, p, "sent", attempts=1, sent_at=datetime.now(UTC))
                    ids[worker] = p.id
    finally:
        engine.dispose()
    return Seeded(database_url, ids)


def server_env(database_url: str, mturk: MTurkStandIn, prolific: ProlificStandIn) -> dict[str, str]:
    return {
        "CALIB_DATABASE_URL": database_url,
        "CALIB_ADMIN_TOKEN": STRONG["admin_token"],
        "CALIB_ADMIN_PASSWORD": STRONG["admin_password"],
        "CALIB_SECRET_KEY": STRONG["secret_key"],
        "CALIB_MTURK_ACCESS_KEY_ID": TEST_KEYS["aws_access_key_id"],
        "CALIB_MTURK_SECRET_ACCESS_KEY": TEST_KEYS["aws_secret_access_key"],
        # boto3's own variable for the mturk client's endpoint: the stand-in.
        "AWS_ENDPOINT_URL_MTURK": mturk.url,
        "CALIB_PROLIFIC_TOKEN": prolific.token,
        "CALIB_PROLIFIC_API_URL": prolific.url,
    }


def stored_calls(database_url: str, ids: dict[str, int]) -> list[dict[str, Any]]:
    worker_of = {pid: worker for worker, pid in ids.items()}
    engine = build_engine(database_url)
    try:
        with Session(engine) as session:
            return [
                {
                    "worker": worker_of[c.participant_id or 0],
                    "action": c.action,
                    "status": c.status,
                    "attempts": c.attempts,
                    "external_id": c.external_id,
                    "lease_owner": c.lease_owner,
                    "lease_expires_at": c.lease_expires_at,
                }
                for c in session.scalars(select(PayoutCall).order_by(PayoutCall.id))
            ]
    finally:
        engine.dispose()


def run_payouts(server: LiveServer) -> httpx.Response:
    return httpx.post(
        f"{server.base_url}/api/admin/payouts", json={"send": True}, headers=AUTH, timeout=120
    )


def run_payouts_on(connection: http.client.HTTPConnection) -> tuple[int, Any]:
    """A run on a connection of its own, so that the worker it is sent to is known."""
    headers = {**AUTH, "Content-Type": "application/json"}
    body = json.dumps({"send": True})
    connection.request("POST", "/api/admin/payouts", body=body, headers=headers)
    answer = connection.getresponse()
    return answer.status, json.loads(answer.read())


def wait_for(what: Callable[[], bool], timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while not what():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)


def test_two_workers_racing_send_each_call_once(
    database_url: str,
    tmp_path: Path,
    stimulus_bundle: Path,
    start_live_server: Callable[..., LiveServer],
    mturk: MTurkStandIn,
    prolific: ProlificStandIn,
) -> None:
    seeded = seed(
        database_url,
        tmp_path / "seed",
        stimulus_bundle,
        mturk,
        prolific,
        approved_on_prolific={"PIDEARLIER": "0.40"},
        mturk_workers={"WMTURK": "0.50"},
        prolific_workers={"PIDLATER": "0.30"},
    )
    server = start_live_server(env=server_env(database_url, mturk, prolific), workers=2)
    # One run in each worker: two processes, as on the day.
    connections = server.connections_to_workers(2)
    mturk.delay = prolific.delay = SLOW_S
    with ThreadPoolExecutor(2) as pool:
        first = pool.submit(run_payouts_on, connections[0])
        time.sleep(GAP_S)
        second = pool.submit(run_payouts_on, connections[1])
        answers = [first.result(), second.result()]
    for connection in connections:
        connection.close()
    # Neither run is turned away: a call the other run is sending is left to it.
    assert [status for status, _body in answers] == [200, 200], answers

    # The platforms got each call once.
    assert mturk.calls("ApproveAssignment") == [{"AssignmentId": "ASSIGN-WMTURK"}]
    assert [(b["WorkerId"], b["BonusAmount"]) for b in mturk.bonuses] == [("WMTURK", "0.50")]
    assert len(mturk.calls("SendBonus")) == 1
    transitions = [r.path for r in prolific.posts() if r.path.endswith("/transition/")]
    assert transitions == ["/api/v1/submissions/SUBPIDLATER/transition/"]
    bulks = {bulk: data["lines"] for bulk, data in prolific.bulks.items()}
    assert sorted(bulks.values()) == [["PIDEARLIER,0.40"], ["PIDLATER,0.30"]], bulks
    assert prolific.paid == dict.fromkeys(bulks, 1)
    assert prolific.submissions == {"SUBPIDEARLIER": "APPROVED", "SUBPIDLATER": "APPROVED"}

    # The database records each call once, as sent, with the bulk that was paid.
    stored = stored_calls(database_url, seeded.ids)
    assert sorted((c["worker"], c["action"], c["status"]) for c in stored) == [
        ("PIDEARLIER", "approve", "sent"),
        ("PIDEARLIER", "bonus", "sent"),
        ("PIDLATER", "approve", "sent"),
        ("PIDLATER", "bonus", "sent"),
        ("WMTURK", "approve", "sent"),
        ("WMTURK", "bonus", "sent"),
    ]
    assert all(c["attempts"] == 1 and c["lease_owner"] is None for c in stored)
    assert {c["external_id"] for c in stored if c["external_id"]} == set(bulks)
    # And a run that met a call the other was sending said so.
    states = [c["state"] for _status, body in answers for c in body["calls"]]
    assert "in_progress" in states, [body["calls"] for _status, body in answers]

    # A third run finds everything sent and sends nothing.
    mturk.delay = prolific.delay = 0
    before = (len(mturk.operations), len(prolific.requests))
    third = run_payouts(server)
    assert third.status_code == 200 and third.json()["counts"] == {"sent": 6}
    assert (len(mturk.operations), len(prolific.requests)) == before


def test_a_call_of_a_killed_server_is_checked_before_it_is_sent_again(
    database_url: str,
    tmp_path: Path,
    stimulus_bundle: Path,
    start_live_server: Callable[..., LiveServer],
    mturk: MTurkStandIn,
    prolific: ProlificStandIn,
) -> None:
    """Killed while MTurk approves: MTurk did approve, the answer was lost. Until the dead
    run's lease expires the approval is in progress; after, the next run finds the
    assignment approved (GetAssignment) and does not approve again, then pays once."""
    from app.services.review.leases import LEASE_TIME

    seeded = seed(
        database_url,
        tmp_path / "seed",
        stimulus_bundle,
        mturk,
        prolific,
        mturk_workers={"WKILLED": "0.50"},
    )
    server = start_live_server(env=server_env(database_url, mturk, prolific))
    mturk.delay = SLOW_S
    errors: list[Exception] = []

    def killed_run() -> None:
        try:
            run_payouts(server)
        except httpx.HTTPError as exc:
            errors.append(exc)

    run = threading.Thread(target=killed_run)
    run.start()
    wait_for(lambda: len(mturk.calls("ApproveAssignment")) == 1)
    server.kill()
    run.join()
    assert len(errors) == 1  # the run's answer never came
    wait_for(lambda: mturk.assignments["ASSIGN-WKILLED"] == "Approved")  # MTurk did it
    mturk.delay = 0
    [approve] = stored_calls(database_url, seeded.ids)
    assert (approve["action"], approve["status"]) == ("approve", "pending")
    assert approve["lease_owner"] is not None
    expires = approve["lease_expires_at"]

    platforms = Platforms(mturk=MTurk(mturk_client(mturk.url), sandbox=False))
    engine = build_engine(database_url)
    try:
        with Session(engine, expire_on_commit=False) as session:
            # The lease still runs: in progress, nothing sent.
            still = payouts.send(session, platforms, now=expires - timedelta(seconds=1))
            assert [(c["action"], c["state"]) for c in still["calls"]] == [
                ("approve", "in_progress"),
                ("bonus", "skipped"),
            ]
            assert len(mturk.operations) == 1
            # Expired: checked with MTurk first, found approved, not approved again.
            after = payouts.send(session, platforms, now=expires + timedelta(seconds=1))
            assert after["counts"] == {"sent": 2}
            assert expires - LEASE_TIME < datetime.now(UTC) < expires
    finally:
        engine.dispose()
    assert [op.name for op in mturk.operations] == [
        "ApproveAssignment",
        "GetAssignment",
        "SendBonus",
    ]
    assert [(b["WorkerId"], b["BonusAmount"]) for b in mturk.bonuses] == [("WKILLED", "0.50")]
    stored = stored_calls(database_url, seeded.ids)
    assert [(c["action"], c["status"], c["attempts"]) for c in stored] == [
        ("approve", "sent", 2),
        ("bonus", "sent", 1),
    ]
