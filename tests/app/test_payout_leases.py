"""The lease that lets one run at a time send a payout call (app/services/review/leases.py): taken
once, refused while another run holds it, free again once it expires, and every later
write of a run that lost it refused; and what the payout runs make of it, two sessions on
one database standing for two processes: a call being sent elsewhere is in progress and
not sent, a call whose lease expired is checked with the platform first, and a
participant deleted or re-reviewed after the run listed them gets no call."""

from __future__ import annotations

import threading
import time
from datetime import UTC, datetime, timedelta
from decimal import Decimal
from typing import Any

from botocore.stub import Stubber
from fastapi.testclient import TestClient
from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from app.db import build_engine, write_transaction
from app.deps import known_participant
from app.main import create_app
from app.models import Base, Participant, PayoutCall
from app.services.recruitment.platforms import MTurk, Platforms, Prolific
from app.services.review import leases, payouts
from app.services.review.review import set_review
from tests.app.admin_factory import AUTH, add_participant, prolific_approval, session_for
from tests.support.mturk import mturk_client
from tests.support.prolific import ProlificStandIn

T0 = datetime(2027, 2, 1, 12, 0, tzinfo=UTC)
# The lease owner of a run whose process died.
DEAD_RUN = "gone-host:4242:deadbeef"


def reviewed(world: dict[str, Any], worker: str, **review: Any) -> Participant:
    """A finished MTurk participant (no game points: no bonus unless given), reviewed."""
    p = add_participant(world["session"], world["set"], worker_id=worker)
    fields: dict[str, Any] = {"decision": "approve", "reason": None, "bonus": None, **review}
    set_review(world["session"], p.public_id, **fields)
    return p


def on_prolific(world: dict[str, Any], server: ProlificStandIn, worker: str) -> Participant:
    p = add_participant(world["session"], world["set"], worker_id=worker)
    p.source, p.assignment_id, p.hit_id = "prolific", f"SUB{worker}", "STUDY1"
    world["session"].commit()
    server.submissions[p.assignment_id] = "AWAITING REVIEW"
    return p


def stored_call(world: dict[str, Any], p: Participant, **values: Any) -> PayoutCall:
    session = world["session"]
    call = PayoutCall(
        participant_id=p.id,
        platform="mturk",
        action="approve",
        request={"AssignmentId": p.assignment_id},
        unique_token=f"approve-{p.public_id}-1",
        status="pending",
        attempts=0,
        **values,
    )
    session.add(call)
    session.commit()
    return call


def calls(world: dict[str, Any]) -> list[PayoutCall]:
    session = world["session"]
    session.expire_all()
    return list(session.scalars(select(PayoutCall).order_by(PayoutCall.id)))


# -- the lease -------------------------------------------------------------------------------


def test_a_lease_is_taken_once_held_until_it_expires_and_lost_by_a_late_run(
    world: dict[str, Any],
) -> None:
    p = reviewed(world, "WLEASE")
    mine = stored_call(world, p)
    other_session = session_for(world["settings"])
    theirs = other_session.get(PayoutCall, mine.id)
    assert theirs is not None
    a, b = world["session"], other_session

    with write_transaction(a):
        assert leases.take(a, mine, "run-a", T0)
    assert (mine.lease_owner, mine.lease_expires_at) == ("run-a", T0 + leases.LEASE_TIME)
    assert (mine.status, mine.attempts, mine.attempted_at) == ("pending", 1, T0)

    # Held elsewhere: refused, and what was read says who holds it.
    with write_transaction(b):
        assert not leases.take(b, theirs, "run-b", T0 + timedelta(minutes=5))
    assert theirs.lease_owner == "run-a" and theirs.attempts == 1
    assert leases.held(theirs, T0 + timedelta(minutes=5))

    # The holder renews it at each step; the lease runs from the renewal.
    renewed = T0 + timedelta(minutes=8)
    with write_transaction(a):
        assert leases.renew(a, mine, "run-a", renewed, stage="created")
    with write_transaction(b):
        assert not leases.take(b, theirs, "run-b", renewed + leases.LEASE_TIME / 2)
    assert leases.held(theirs, renewed + leases.LEASE_TIME - timedelta(seconds=1))
    assert not leases.held(theirs, renewed + leases.LEASE_TIME)

    # Expired (the holder died): the next run takes it, counting its attempt.
    late = renewed + leases.LEASE_TIME + timedelta(seconds=1)
    with write_transaction(b):
        assert leases.take(b, theirs, "run-b", late)
    assert (theirs.lease_owner, theirs.attempts, theirs.stage) == ("run-b", 2, "created")

    # The first run, back late, can neither store an answer nor take another step.
    with write_transaction(a):
        assert not leases.release(a, mine, "run-a", status="sent")
        assert not leases.renew(a, mine, "run-a", late, stage="paying")
    assert (mine.status, mine.stage, mine.lease_owner) == ("pending", "created", "run-b")

    with write_transaction(b):
        assert leases.release(b, theirs, "run-b", status="sent", sent_at=late)
    assert (theirs.status, theirs.lease_owner, theirs.lease_expires_at) == ("sent", None, None)
    # A sent call is never taken again.
    with write_transaction(a):
        assert not leases.take(a, mine, "run-c", late + timedelta(days=1))
    other_session.close()


def test_of_runs_taking_one_lease_at_once_exactly_one_gets_it(world: dict[str, Any]) -> None:
    p = reviewed(world, "WTOGETHER")
    call_id = stored_call(world, p).id
    runs = 6
    barrier = threading.Barrier(runs)
    won: list[str] = []

    def run(k: int) -> None:
        with session_for(world["settings"]) as session:
            call = session.get(PayoutCall, call_id)
            assert call is not None
            session.commit()
            barrier.wait()
            with write_transaction(session):
                if leases.take(session, call, f"run-{k}", T0):
                    won.append(f"run-{k}")

    threads = [threading.Thread(target=run, args=(k,)) for k in range(runs)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert len(won) == 1
    [call] = calls(world)
    assert (call.lease_owner, call.attempts) == (won[0], 1)


# -- payout runs that overlap ----------------------------------------------------------------


def test_a_call_another_run_is_sending_is_in_progress_and_not_sent_again(
    world: dict[str, Any], prolific: ProlificStandIn
) -> None:
    """Two runs at once on two sessions (two processes, as far as the database can tell):
    the second finds the first sending the approval, says so and leaves it, bonus too."""
    p = on_prolific(world, prolific, "PIDBUSY")
    set_review(world["session"], p.public_id, "approve", None, Decimal("0.25"))
    platforms = Platforms(prolific=Prolific(prolific.url, prolific.token))
    prolific.delay = 1.0
    first: dict[str, Any] = {}

    def first_run() -> None:
        with session_for(world["settings"]) as session:
            first.update(payouts.send(session, platforms))

    thread = threading.Thread(target=first_run)
    thread.start()
    deadline = time.monotonic() + 10
    while not prolific.requests:
        assert time.monotonic() < deadline
        time.sleep(0.01)
    with session_for(world["settings"]) as session:
        second = payouts.send(session, platforms)
    thread.join()
    assert [(c["action"], c["state"]) for c in second["calls"]] == [
        ("approve", "in_progress"),
        ("bonus", "skipped"),
    ]
    assert "being sent by another run" in second["calls"][0]["note"]
    assert first["counts"] == {"sent": 2}
    assert [r.path for r in prolific.posts()] == [
        "/api/v1/submissions/SUBPIDBUSY/transition/",
        "/api/v1/submissions/bonus-payments/",
        "/api/v1/bulk-bonus-payments/bulk1/pay/",
    ]
    assert prolific.paid == {"bulk1": 1}
    assert [(c.action, c.status, c.attempts, c.lease_owner) for c in calls(world)] == [
        ("approve", "sent", 1, None),
        ("bonus", "sent", 1, None),
    ]


def test_an_expired_lease_is_checked_with_the_platform_before_anything_is_sent(
    world: dict[str, Any], prolific: ProlificStandIn
) -> None:
    """A run died holding an approval that Prolific did make (its answer was lost). While
    the lease runs the approval is in progress; once it expires, the submission is looked
    at first, found approved, and not transitioned again."""
    p = on_prolific(world, prolific, "PIDDEAD")
    set_review(world["session"], p.public_id, "approve", None, None)
    prolific.submissions["SUBPIDDEAD"] = "APPROVED"
    session = world["session"]
    prolific_approval(session, p, "pending", attempts=1, lease_owner=DEAD_RUN, lease_expires_at=T0)
    platforms = Platforms(prolific=Prolific(prolific.url, prolific.token))
    [held] = payouts.plan(session, platforms, T0 - timedelta(seconds=1))
    assert held.state == "in_progress" and DEAD_RUN in held.note
    [expired] = payouts.plan(session, platforms, T0 + timedelta(seconds=1))
    assert expired.state == "retry" and "checked with the platform" in expired.note

    result = payouts.send(session, platforms, now=T0 + timedelta(seconds=1))
    assert [(c["action"], c["state"]) for c in result["calls"]] == [("approve", "sent")]
    assert [(r.method, r.path) for r in prolific.requests] == [
        ("GET", "/api/v1/submissions/SUBPIDDEAD/")
    ]
    [call] = calls(world)
    assert (call.status, call.attempts, call.lease_owner) == ("sent", 2, None)
    assert call.response == {"answer": {"already": "APPROVED"}}


def test_a_pay_request_of_a_dead_run_stays_unconfirmed_after_its_lease_expires(
    world: dict[str, Any], prolific: ProlificStandIn
) -> None:
    p = on_prolific(world, prolific, "PIDPAYING")
    set_review(world["session"], p.public_id, "approve", None, Decimal("0.40"))
    session = world["session"]
    prolific_approval(session, p, "sent")
    session.add(
        PayoutCall(
            participant_id=p.id,
            platform="prolific",
            action="bonus",
            request={"study_id": "STUDY1", "csv_bonuses": "PIDPAYING,0.40\n"},
            unique_token=f"bonus-{p.public_id}-1",
            status="pending",
            stage="paying",
            external_id="bulk9",
            attempts=1,
            lease_owner=DEAD_RUN,
            lease_expires_at=T0,
        )
    )
    session.commit()
    platforms = Platforms(prolific=Prolific(prolific.url, prolific.token))
    held = payouts.send(session, platforms, now=T0 - timedelta(seconds=1))
    assert [c["state"] for c in held["calls"]] == ["sent", "in_progress"]
    expired = payouts.send(session, platforms, now=T0 + timedelta(seconds=1))
    assert [c["state"] for c in expired["calls"]] == ["sent", "unconfirmed"]
    assert prolific.requests == []


# -- a participant deleted, or re-reviewed, after the run listed them ------------------------


def delete_participant(database_url: str, participant_id: int) -> None:
    """Every row of the participant gone, as a deletion on request removes them."""
    engine = build_engine(database_url)
    try:
        with Session(engine) as session, session.begin():
            for table in reversed(Base.metadata.sorted_tables):
                for key in table.foreign_keys:
                    if key.column.table.name == Participant.__tablename__:
                        session.execute(delete(table).where(key.parent == participant_id))
            session.execute(delete(Participant).where(Participant.id == participant_id))
    finally:
        engine.dispose()


def test_a_participant_deleted_after_the_listing_gets_no_call(world: dict[str, Any]) -> None:
    first = reviewed(world, "WFIRST")
    gone = reviewed(world, "WGONE")
    client = mturk_client()
    database_url = world["settings"].resolved_database_url

    def delete_the_other(**_kwargs: Any) -> None:
        delete_participant(database_url, gone.id)

    client.meta.events.register("after-call.mturk.ApproveAssignment", delete_the_other, "del")
    with Stubber(client) as stubber:
        stubber.add_response("approve_assignment", {}, {"AssignmentId": "ASSIGN-WFIRST"})
        result = payouts.send(world["session"], Platforms(mturk=MTurk(client, sandbox=False)))
        stubber.assert_no_pending_responses()  # nothing for WGONE
    states = {c["worker_id"]: (c["state"], c["note"]) for c in result["calls"]}
    assert states["WFIRST"] == ("sent", "")
    assert states["WGONE"] == (
        "skipped",
        "the participant's record is gone (deleted): nothing is sent",
    )
    assert [(c.participant_id, c.action) for c in calls(world)] == [(first.id, "approve")]


def test_a_review_changed_after_the_listing_is_not_sent_as_listed(
    world: dict[str, Any],
) -> None:
    reviewed(world, "WFIRST")
    changed = reviewed(world, "WCHANGED")
    client = mturk_client()

    def change_the_other(**_kwargs: Any) -> None:
        with session_for(world["settings"]) as other:
            set_review(other, changed.public_id, "reject", "Answered at random", None)

    client.meta.events.register("after-call.mturk.ApproveAssignment", change_the_other, "chg")
    with Stubber(client) as stubber:
        stubber.add_response("approve_assignment", {}, {"AssignmentId": "ASSIGN-WFIRST"})
        result = payouts.send(world["session"], Platforms(mturk=MTurk(client, sandbox=False)))
        stubber.assert_no_pending_responses()  # WCHANGED's approval is not sent
    states = {c["worker_id"]: (c["state"], c["note"]) for c in result["calls"]}
    assert states["WCHANGED"][0] == "skipped"
    assert "the review changed" in states["WCHANGED"][1]


def test_a_review_of_a_participant_gone_after_the_lookup_is_404(world: dict[str, Any]) -> None:
    gone = add_participant(world["session"], world["set"])
    delete_participant(world["settings"].resolved_database_url, gone.id)
    app = create_app(world["settings"])
    # The dependency found the participant; the row went before the route read it.
    app.dependency_overrides[known_participant] = lambda participant_id: participant_id
    with TestClient(app) as client:
        url = f"/api/admin/participants/{gone.public_id}"
        out = client.post(f"{url}/review", json={"decision": "approve"}, headers=AUTH)
        assert (out.status_code, out.json()) == (404, {"detail": "unknown participant"})
        assert client.get(url, headers=AUTH).status_code == 404
