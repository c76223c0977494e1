"""Reviewing and paying participants: the review API and its rules, MTurk's batch-review and
the bonus exports, payouts through a real boto3 ``mturk`` client under botocore's Stubber
and through a stand-in Prolific server, sending nothing twice (also after a crash between
recording a call and its answer), and the HIT expiring when recruitment closes."""

from __future__ import annotations

import csv
import io
import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
from botocore.stub import Stubber
from fastapi.testclient import TestClient
from sqlalchemy import select

from app.main import create_app
from app.models import Participant, PayoutCall, Study
from app.services.recruitment.platforms import HIT_EXPIRED_AT, MTurk, Platforms, Prolific
from app.services.review import payouts
from app.services.review.exports import pseudonym
from tests.app.admin_factory import (
    AUTH,
    BEST_GAME,
    SLOW_GAME,
    STRONG,
    RobotAnswers,
    add_participant,
    prolific_approval,
    reachable_queries,
)
from tests.support.mturk import mturk_client
from tests.support.prolific import ProlificStandIn

PROJECT_ROOT = Path(__file__).resolve().parents[2]


class Crash(BaseException):
    """The process dying: nothing in the payouts catches it."""


@pytest.fixture
def stubbed() -> Iterator[tuple[Any, Stubber]]:
    client = mturk_client()
    with Stubber(client) as stubber:
        yield client, stubber


def set_bonus_rule(world: dict[str, Any], per_point: float = 0.10, top: float = 1.00) -> None:
    session = world["session"]
    study = session.get(Study, 1)
    study.config = {
        "bonus": {"per_point": per_point, "currency": "USD", "max": top, "reason": "Team bonus"}
    }
    session.commit()


def finished(world: dict[str, Any], game: Any = BEST_GAME, **kwargs: Any) -> Participant:
    """A completed participant whose three games scored +2 each (BEST_GAME) or 0."""
    stimulus_set = world["set"]
    robots = {
        r: RobotAnswers(selected=reachable_queries(stimulus_set, r)[:2], moves=game)
        for r in ("A", "B", "C")
    }
    return add_participant(world["session"], stimulus_set, robots=robots, **kwargs)


def prolific_participant(world: dict[str, Any], server: ProlificStandIn, name: str) -> Participant:
    p = finished(world, worker_id=f"PID{name}")
    p.source, p.assignment_id, p.hit_id = "prolific", f"SUB{name}", "STUDY1"
    world["session"].commit()
    server.submissions[p.assignment_id] = "AWAITING REVIEW"
    return p


def review(client: TestClient, p: Participant, **body: Any) -> Any:
    return client.post(f"/api/admin/participants/{p.public_id}/review", json=body, headers=AUTH)


def calls(world: dict[str, Any]) -> list[PayoutCall]:
    session = world["session"]
    session.expire_all()
    return list(session.scalars(select(PayoutCall).order_by(PayoutCall.id)))


# -- review ----------------------------------------------------------------------------------


def test_review_rules(world: dict[str, Any]) -> None:
    set_bonus_rule(world)
    best = finished(world)
    slow = finished(world, game=SLOW_GAME)
    unfinished = add_participant(world["session"], world["set"], status="active")
    with TestClient(create_app(world["settings"])) as client:
        # The rule: 0.10 per point, 3 games of +2 -> 0.60; a game of 0 points pays nothing.
        out = review(client, best, decision="approve", reason=None, bonus=None)
        assert out.status_code == 200, out.text
        assert out.json()["bonus"] == "0.60" and out.json()["bonus_from_rule"] is True
        assert review(client, slow, decision="approve").json()["bonus"] == "0.00"
        # The rule's cap.
        set_bonus_rule(world, per_point=1.0, top=0.75)
        assert review(client, best, decision="approve").json()["bonus"] == "0.75"
        given = review(client, best, decision="approve", bonus=0.25).json()
        assert given["bonus"] == "0.25" and given["bonus_from_rule"] is False

        # A rejection needs a reason; 422 names the field.
        refused = review(client, best, decision="reject")
        assert refused.status_code == 422
        assert refused.json()["detail"][0]["loc"] == ["body", "reason"]
        assert review(client, best, decision="reject", reason="  ").status_code == 422
        for bad in (-0.01, 0.755, 1000, "lots"):
            out = review(client, best, decision="approve", bonus=bad)
            assert out.status_code == 422, bad
            assert out.json()["detail"][0]["loc"] == ["body", "bonus"]
        # Above the study config's bonus.max.
        over = review(client, best, decision="approve", bonus=0.80)
        assert over.status_code == 422 and "bonus.max" in over.json()["detail"][0]["msg"]
        assert review(client, best, decision="maybe").status_code == 422

        # Changed freely until sent.
        rejected = review(client, best, decision="reject", reason="failed the checks")
        assert rejected.status_code == 200
        assert rejected.json()["decision"] == "reject" and rejected.json()["bonus"] == "0.00"
        detail = client.get(f"/api/admin/participants/{best.public_id}", headers=AUTH).json()
        assert detail["review"]["decision"] == "reject"
        assert detail["review"]["reason"] == "failed the checks"
        assert detail["review"]["locked"] is False

        # Not finished: 409. Unknown: 404.
        out = review(client, unfinished, decision="approve")
        assert out.status_code == 409 and "not finished" in out.json()["detail"]
        assert (
            client.post(
                "/api/admin/participants/nobody/review", json={"decision": "approve"}, headers=AUTH
            ).status_code
            == 404
        )


def test_review_needs_credentials_and_csrf(world: dict[str, Any]) -> None:
    p = finished(world)
    url = f"/api/admin/participants/{p.public_id}/review"
    with TestClient(create_app(world["settings"])) as client:
        assert client.post(url, json={"decision": "approve"}).status_code == 401
        bad = {"Authorization": "Bearer wrong-token"}
        assert client.post(url, json={"decision": "approve"}, headers=bad).status_code == 401
        # The dashboard's session: without its CSRF header, 403; with it, accepted.
        page = client.get("/admin/login")
        token = page.text.split('name="csrf" value="')[1].split('"')[0]
        client.post(
            "/admin/login",
            data={"password": STRONG["admin_password"], "csrf": token},
            follow_redirects=False,
        )
        overview = client.get("/admin").text
        csrf = overview.split('data-csrf="')[1].split('"')[0]
        # The dashboard's button and its module; the participant's review form and its own.
        assert 'id="payouts-send"' in overview and "js/admin-payouts.js" in overview
        assert client.get("/static/js/admin-payouts.js").status_code == 200
        page = client.get(f"/admin/participants/{p.public_id}").text
        assert 'id="review-form"' in page and "js/admin-review.js" in page
        assert client.post(url, json={"decision": "approve"}).status_code == 403
        ok = client.post(url, json={"decision": "approve"}, headers={"X-CSRF-Token": csrf})
        assert ok.status_code == 200 and ok.json()["reviewed_by"] == "session"
        assert client.post("/api/admin/payouts", json={"send": False}).status_code == 403


def test_a_sent_decision_can_no_longer_change(
    world: dict[str, Any], stubbed: tuple[Any, Stubber]
) -> None:
    client_, stubber = stubbed
    set_bonus_rule(world)
    p = finished(world)
    platforms = Platforms(mturk=MTurk(client_, sandbox=False))
    with TestClient(create_app(world["settings"], platforms)) as client:
        assert review(client, p, decision="approve", bonus=0).status_code == 200
        stubber.add_response("approve_assignment", {}, {"AssignmentId": p.assignment_id})
        sent = client.post("/api/admin/payouts", json={"send": True}, headers=AUTH).json()
        stubber.assert_no_pending_responses()
        assert sent["counts"] == {"sent": 1}
        out = review(client, p, decision="reject", reason="too late")
        assert out.status_code == 409
        assert "already sent to mturk" in out.json()["detail"]
        assert "can no longer change" in out.json()["detail"]


# -- exports ---------------------------------------------------------------------------------


def test_review_and_bonus_exports(world: dict[str, Any], prolific: ProlificStandIn) -> None:
    set_bonus_rule(world)
    approved = finished(world, worker_id="WAPPROVED")
    rejected = finished(world, worker_id="WREJECTED")
    given = finished(world, worker_id="WGIVEN", game=SLOW_GAME)
    nothing = finished(world, worker_id="WZERO", game=SLOW_GAME)
    finished(world, worker_id="WUNREVIEWED")
    on_prolific = prolific_participant(world, prolific, "P1")
    with TestClient(create_app(world["settings"])) as client:
        review(client, approved, decision="approve")
        review(client, rejected, decision="reject", reason="=HYPERLINK(bad) answers")
        review(client, given, decision="approve", bonus=0.3)
        review(client, nothing, decision="approve")
        review(client, on_prolific, decision="approve", bonus=0.5)

        def get(table: str, fmt: str, identify: bool = True) -> Any:
            extra = "&identify=true" if identify else ""
            out = client.get(f"/api/admin/export?table={table}&format={fmt}{extra}", headers=AUTH)
            assert out.status_code == 200, out.text
            return out

        text = get("mturk_review", "csv").text
        assert text.splitlines()[0] == "AssignmentId,WorkerId,Approve,Reject"
        frame = pd.read_csv(io.StringIO(text), keep_default_na=False)
        assert list(frame.columns) == ["AssignmentId", "WorkerId", "Approve", "Reject"]
        rows = {r.WorkerId: r for r in frame.itertuples()}
        assert set(rows) == {"WAPPROVED", "WREJECTED", "WGIVEN", "WZERO"}  # MTurk, reviewed
        assert rows["WAPPROVED"].AssignmentId == "ASSIGN-WAPPROVED"
        assert (rows["WAPPROVED"].Approve, rows["WAPPROVED"].Reject) == ("x", "")
        # The formula guard holds for the researcher's reason, in CSV only.
        assert (rows["WREJECTED"].Approve, rows["WREJECTED"].Reject) == (
            "",
            "'=HYPERLINK(bad) answers",
        )
        records = get("mturk_review", "json").json()
        assert {"AssignmentId": "ASSIGN-WREJECTED", "WorkerId": "WREJECTED", "Approve": None,
                "Reject": "=HYPERLINK(bad) answers"} in records  # fmt: skip

        bonuses = pd.read_csv(io.StringIO(get("bonuses", "csv").text))
        assert list(bonuses.columns) == [
            "platform",
            "worker_id",
            "assignment_id",
            "amount",
            "reason",
        ]
        got = {r.worker_id: (r.platform, r.assignment_id, r.amount) for r in bonuses.itertuples()}
        assert got == {
            "WAPPROVED": ("mturk", "ASSIGN-WAPPROVED", 0.6),
            "WGIVEN": ("mturk", "ASSIGN-WGIVEN", 0.3),
            "PIDP1": ("prolific", "SUBP1", 0.5),
        }
        assert set(bonuses["reason"]) == {"Team bonus"}
        assert bonuses["amount"].dtype == float
        # amounts with two decimals as written (0.60, not 0.6), numbers in JSON
        amounts = [line.split(",")[3] for line in get("bonuses", "csv").text.splitlines()[1:]]
        assert sorted(amounts) == ["0.30", "0.50", "0.60"]
        assert sorted(r["amount"] for r in get("bonuses", "json").json()) == [0.3, 0.5, 0.6]

        # The participants export carries each review and its bonus.
        people = pd.read_csv(io.StringIO(get("participants", "csv").text))
        by_worker = {r.worker: r for r in people.itertuples()}
        assert (by_worker["WAPPROVED"].review, by_worker["WAPPROVED"].bonus) == ("approve", 0.6)
        assert by_worker["WREJECTED"].review == "reject"
        assert by_worker["WREJECTED"].review_reason == "'=HYPERLINK(bad) answers"
        assert by_worker["WREJECTED"].bonus == 0.0
        assert pd.isna(by_worker["WUNREVIEWED"].review) and pd.isna(by_worker["WUNREVIEWED"].bonus)
        assert people["bonus"].dtype == float
        written = {r["bonus"] for r in csv.DictReader(io.StringIO(get("participants", "csv").text))}
        assert {"0.60", "0.30", "0.00", ""} <= written
        records = {r["worker"]: r for r in get("participants", "json").json()}
        assert records["WGIVEN"]["bonus"] == 0.3 and records["WGIVEN"]["review"] == "approve"
        assert records["WUNREVIEWED"]["bonus"] is None

        # Pseudonymised unless identify=true, like every other export.
        hidden = pd.read_csv(io.StringIO(get("mturk_review", "csv", identify=False).text))
        assert "WAPPROVED" not in set(hidden["WorkerId"])
        assert pseudonym(STRONG["secret_key"], "WAPPROVED") in set(hidden["WorkerId"])

        dictionary = client.get("/api/admin/export/dictionary", headers=AUTH).json()
        assert [c["name"] for c in dictionary["mturk_review"]["columns"]] == [
            "AssignmentId",
            "WorkerId",
            "Approve",
            "Reject",
        ]
        assert [c["name"] for c in dictionary["bonuses"]["columns"]] == [
            "platform",
            "worker_id",
            "assignment_id",
            "amount",
            "reason",
        ]
        people = get("participants", "json").json()
        codes = {r["worker"]: r["completion_code"] for r in people}
        assert "completion_code" in people[0]
        assert set(codes) >= {"WAPPROVED", "WREJECTED"}


# -- MTurk -----------------------------------------------------------------------------------


def test_mturk_approves_rejects_and_pays_once(
    world: dict[str, Any], stubbed: tuple[Any, Stubber]
) -> None:
    client_, stubber = stubbed
    set_bonus_rule(world)
    good = finished(world, worker_id="WGOOD")
    bad = finished(world, worker_id="WBAD")
    sandbox = finished(world, worker_id="WSANDBOX", mode="sandbox")
    debug = finished(world, worker_id="WDEBUG", mode="debug")
    with TestClient(create_app(world["settings"])) as client:
        review(client, good, decision="approve")
        review(client, bad, decision="reject", reason="Answered at random")
        review(client, sandbox, decision="approve")
        review(client, debug, decision="approve")
    platforms = Platforms(mturk=MTurk(client_, sandbox=False))
    session = world["session"]

    dry = payouts.plan(session, platforms)
    states = {(c.worker_id, c.action): c.state for c in dry}
    assert states == {
        ("WGOOD", "approve"): "to_send",
        ("WGOOD", "bonus"): "to_send",
        ("WBAD", "reject"): "to_send",
        ("WSANDBOX", "approve"): "skipped",
        ("WSANDBOX", "bonus"): "skipped",
        ("WDEBUG", "approve"): "skipped",
        ("WDEBUG", "bonus"): "skipped",
    }
    assert calls(world) == []  # a dry run stores nothing

    token = f"bonus-{good.public_id}-1"
    stubber.add_response("approve_assignment", {}, {"AssignmentId": "ASSIGN-WGOOD"})
    stubber.add_response(
        "send_bonus",
        {},
        {
            "WorkerId": "WGOOD",
            "BonusAmount": "0.60",
            "AssignmentId": "ASSIGN-WGOOD",
            "Reason": "Team bonus",
            "UniqueRequestToken": token,
        },
    )
    stubber.add_response(
        "reject_assignment",
        {},
        {"AssignmentId": "ASSIGN-WBAD", "RequesterFeedback": "Answered at random"},
    )
    result = payouts.send(session, platforms)
    stubber.assert_no_pending_responses()
    assert result["counts"] == {"sent": 3, "skipped": 4}
    stored = calls(world)
    assert [(c.action, c.status) for c in stored] == [
        ("approve", "sent"),
        ("bonus", "sent"),
        ("reject", "sent"),
    ]
    assert stored[1].unique_token == token and stored[1].request["UniqueRequestToken"] == token
    assert all(c.sent_at is not None and c.created_at <= c.sent_at for c in stored)

    # Again: nothing is sent (the Stubber has no response queued: any call would raise).
    again = payouts.send(session, platforms)
    assert again["counts"] == {"sent": 3, "skipped": 4}
    assert len(calls(world)) == 3


def test_a_crash_between_recording_and_the_answer_is_sent_once(
    world: dict[str, Any], stubbed: tuple[Any, Stubber]
) -> None:
    """MTurk paid the bonus, but the process died before it stored the answer: the next run
    sends the same UniqueRequestToken, MTurk refuses it as used, and the call is sent."""
    client_, stubber = stubbed
    set_bonus_rule(world)
    p = finished(world, worker_id="WCRASH")
    with TestClient(create_app(world["settings"])) as client:
        review(client, p, decision="approve")
    platforms = Platforms(mturk=MTurk(client_, sandbox=False))
    session = world["session"]
    bonus = {
        "WorkerId": "WCRASH",
        "BonusAmount": "0.60",
        "AssignmentId": "ASSIGN-WCRASH",
        "Reason": "Team bonus",
        "UniqueRequestToken": f"bonus-{p.public_id}-1",
    }

    def die(**_kwargs: Any) -> None:
        raise Crash("killed after MTurk answered")

    client_.meta.events.register("after-call.mturk.SendBonus", die, unique_id="crash")
    stubber.add_response("approve_assignment", {}, {"AssignmentId": "ASSIGN-WCRASH"})
    stubber.add_response("send_bonus", {}, bonus)
    with pytest.raises(Crash):
        payouts.send(session, platforms)
    session.rollback()
    stubber.assert_no_pending_responses()
    stored = calls(world)
    assert [(c.action, c.status) for c in stored] == [("approve", "sent"), ("bonus", "pending")]
    assert stored[1].attempts == 1
    with TestClient(create_app(world["settings"])) as client:
        assert review(client, p, decision="reject", reason="x").status_code == 409

    # The re-run: the same token, refused as used, means paid.
    client_.meta.events.unregister("after-call.mturk.SendBonus", unique_id="crash")
    plan = {c.action: c.state for c in payouts.plan(session, platforms)}
    assert plan == {"approve": "sent", "bonus": "retry"}
    stubber.add_client_error(
        "send_bonus",
        service_error_code="RequestError",
        service_message=f"The UniqueRequestToken {bonus['UniqueRequestToken']} has already "
        "been used.",
        expected_params=bonus,
    )
    result = payouts.send(session, platforms)
    stubber.assert_no_pending_responses()
    assert result["counts"] == {"sent": 2}
    stored = calls(world)
    assert [(c.action, c.status, c.attempts) for c in stored] == [
        ("approve", "sent", 1),
        ("bonus", "sent", 2),
    ]
    assert stored[1].unique_token == bonus["UniqueRequestToken"]
    assert payouts.send(session, platforms)["counts"] == {"sent": 2}  # and nothing more


def test_a_retried_approval_meets_an_approved_assignment(
    world: dict[str, Any], stubbed: tuple[Any, Stubber]
) -> None:
    client_, stubber = stubbed
    p = finished(world, worker_id="WAGAIN", game=SLOW_GAME)
    with TestClient(create_app(world["settings"])) as client:
        review(client, p, decision="approve")
    platforms = Platforms(mturk=MTurk(client_, sandbox=False))
    session = world["session"]
    client_.meta.events.register(
        "after-call.mturk.ApproveAssignment", lambda **_k: (_ for _ in ()).throw(Crash()), "c"
    )
    stubber.add_response("approve_assignment", {}, {"AssignmentId": "ASSIGN-WAGAIN"})
    with pytest.raises(Crash):
        payouts.send(session, platforms)
    session.rollback()
    client_.meta.events.unregister("after-call.mturk.ApproveAssignment", unique_id="c")
    # The pending approval is looked at first (GetAssignment) and not sent again.
    stubber.add_response(
        "get_assignment",
        {"Assignment": {"AssignmentId": "ASSIGN-WAGAIN", "AssignmentStatus": "Approved"}},
        {"AssignmentId": "ASSIGN-WAGAIN"},
    )
    assert payouts.send(session, platforms)["counts"] == {"sent": 1}
    stubber.assert_no_pending_responses()
    assert [(c.action, c.status) for c in calls(world)] == [("approve", "sent")]


def test_a_refused_approval_meets_an_approved_assignment(
    world: dict[str, Any], stubbed: tuple[Any, Stubber]
) -> None:
    """Approved elsewhere (on MTurk's own pages, say): MTurk refuses the approval, and the
    assignment's status says it is done."""
    client_, stubber = stubbed
    p = finished(world, worker_id="WELSEWHERE", game=SLOW_GAME)
    with TestClient(create_app(world["settings"])) as client:
        review(client, p, decision="approve")
    stubber.add_client_error(
        "approve_assignment",
        service_error_code="RequestError",
        service_message="This operation can be called with a status of: Submitted",
        expected_params={"AssignmentId": "ASSIGN-WELSEWHERE"},
    )
    stubber.add_response(
        "get_assignment",
        {"Assignment": {"AssignmentId": "ASSIGN-WELSEWHERE", "AssignmentStatus": "Approved"}},
        {"AssignmentId": "ASSIGN-WELSEWHERE"},
    )
    platforms = Platforms(mturk=MTurk(client_, sandbox=False))
    assert payouts.send(world["session"], platforms)["counts"] == {"sent": 1}
    stubber.assert_no_pending_responses()


def test_a_refused_call_is_failed_and_retried_with_its_token(
    world: dict[str, Any], stubbed: tuple[Any, Stubber]
) -> None:
    client_, stubber = stubbed
    set_bonus_rule(world)
    p = finished(world, worker_id="WPOOR")
    with TestClient(create_app(world["settings"])) as client:
        review(client, p, decision="approve")
    platforms = Platforms(mturk=MTurk(client_, sandbox=False))
    session = world["session"]
    bonus = {
        "WorkerId": "WPOOR",
        "BonusAmount": "0.60",
        "AssignmentId": "ASSIGN-WPOOR",
        "Reason": "Team bonus",
        "UniqueRequestToken": f"bonus-{p.public_id}-1",
    }
    stubber.add_response("approve_assignment", {}, {"AssignmentId": "ASSIGN-WPOOR"})
    stubber.add_client_error(
        "send_bonus",
        service_error_code="RequestError",
        service_message="You do not have enough funds to pay the bonus.",
        expected_params=bonus,
    )
    assert payouts.send(session, platforms)["counts"] == {"sent": 1, "failed": 1}
    failed = calls(world)[1]
    assert failed.status == "failed" and "enough funds" in (failed.error or "")
    stubber.add_response("send_bonus", {}, bonus)
    assert payouts.send(session, platforms)["counts"] == {"sent": 2}
    stubber.assert_no_pending_responses()


def test_the_sandbox_endpoint_gets_sandbox_participants_only(
    world: dict[str, Any], stubbed: tuple[Any, Stubber]
) -> None:
    client_, stubber = stubbed
    live = finished(world, worker_id="WLIVE", game=SLOW_GAME)
    sandbox = finished(world, worker_id="WSAND", mode="sandbox", game=SLOW_GAME)
    with TestClient(create_app(world["settings"])) as client:
        review(client, live, decision="approve")
        review(client, sandbox, decision="approve")
    platforms = Platforms(mturk=MTurk(client_, sandbox=True))
    stubber.add_response("approve_assignment", {}, {"AssignmentId": "ASSIGN-WSAND"})
    result = payouts.send(world["session"], platforms)
    stubber.assert_no_pending_responses()
    states = {c["worker_id"]: (c["state"], c["note"]) for c in result["calls"]}
    assert states["WSAND"][0] == "sent"
    assert states["WLIVE"] == ("skipped", "live run: not sent while CALIB_MTURK_SANDBOX is on")
    assert [c.sandbox for c in calls(world)] == [True]


def test_the_sandbox_setting_points_boto3_at_the_sandbox(tmp_path: Path) -> None:
    from app.config import Settings

    base = {"var_dir": tmp_path, **STRONG}
    keys = {"mturk_access_key_id": "AKIATEST", "mturk_secret_access_key": "s"}
    assert Platforms.from_settings(Settings(**base)).mturk is None
    live = Platforms.from_settings(Settings(**base, **keys)).mturk
    assert live is not None and not live.sandbox
    assert live.client.meta.endpoint_url == "https://mturk-requester.us-east-1.amazonaws.com"
    sandbox = Platforms.from_settings(Settings(**base, **keys, mturk_sandbox=True)).mturk
    assert sandbox is not None and sandbox.sandbox
    assert (
        sandbox.client.meta.endpoint_url
        == "https://mturk-requester-sandbox.us-east-1.amazonaws.com"
    )


# -- Prolific --------------------------------------------------------------------------------


def prolific_platforms(server: ProlificStandIn) -> Platforms:
    return Platforms(prolific=Prolific(server.url, server.token, "STUDY-DEFAULT"))


def test_prolific_approves_rejects_and_pays_once(
    world: dict[str, Any], prolific: ProlificStandIn
) -> None:
    set_bonus_rule(world)
    good = prolific_participant(world, prolific, "GOOD")
    bad = prolific_participant(world, prolific, "BAD")
    with TestClient(create_app(world["settings"])) as client:
        review(client, good, decision="approve")
        review(client, bad, decision="reject", reason="Did not watch the demonstrations")
    platforms = prolific_platforms(prolific)
    session = world["session"]
    result = payouts.send(session, platforms)
    assert result["counts"] == {"sent": 3}
    posts = [(r.path, r.body) for r in prolific.posts()]
    assert posts == [
        ("/api/v1/submissions/SUBGOOD/transition/", {"action": "APPROVE"}),
        (
            "/api/v1/submissions/bonus-payments/",
            {"study_id": "STUDY1", "csv_bonuses": "PIDGOOD,0.60\n"},
        ),
        ("/api/v1/bulk-bonus-payments/bulk1/pay/", None),
        (
            "/api/v1/submissions/SUBBAD/transition/",
            {
                "action": "REJECT",
                "message": "Did not watch the demonstrations",
                "rejection_category": "OTHER",
            },
        ),
    ]
    assert all(r.headers["Authorization"] == f"Token {prolific.token}" for r in prolific.requests)
    assert prolific.submissions == {"SUBGOOD": "APPROVED", "SUBBAD": "REJECTED"}
    assert prolific.paid == {"bulk1": 1}
    assert calls(world)[1].external_id == "bulk1"

    before = len(prolific.requests)
    assert payouts.send(session, platforms)["counts"] == {"sent": 3}
    assert len(prolific.requests) == before  # nothing sent twice


def test_prolific_retries_pay_the_same_bulk(
    world: dict[str, Any], prolific: ProlificStandIn
) -> None:
    set_bonus_rule(world)
    p = prolific_participant(world, prolific, "RETRY")
    with TestClient(create_app(world["settings"])) as client:
        review(client, p, decision="approve")
    platforms = prolific_platforms(prolific)
    session = world["session"]
    # Prolific refuses the pay request (say, too little balance): failed, the bulk kept.
    prolific.pay_failures = [400]
    assert payouts.send(session, platforms)["counts"] == {"sent": 1, "failed": 1}
    bonus = calls(world)[1]
    assert (bonus.status, bonus.stage, bonus.external_id) == ("failed", "created", "bulk1")
    assert payouts.send(session, platforms)["counts"] == {"sent": 2}
    assert list(prolific.bulks) == ["bulk1"] and prolific.paid == {"bulk1": 1}

    # An unanswered pay request (a 5xx) is never paid again without the researcher's word.
    q = prolific_participant(world, prolific, "LOST")
    with TestClient(create_app(world["settings"])) as client:
        review(client, q, decision="approve")
    prolific.pay_failures = [502]
    result = payouts.send(session, platforms)
    assert {(c["worker_id"], c["action"]): c["state"] for c in result["calls"]}[
        ("PIDLOST", "bonus")
    ] == "pending"
    assert prolific.paid == {"bulk1": 1}
    again = {(c.worker_id, c.action): c.state for c in payouts.plan(session, platforms)}
    assert again[("PIDLOST", "bonus")] == "unconfirmed"
    posts = len(prolific.posts())
    payouts.send(session, platforms)
    assert len(prolific.posts()) == posts
    payouts.send(session, platforms, repay_unconfirmed=True)
    assert prolific.paid == {"bulk1": 1, "bulk2": 1} and list(prolific.bulks) == ["bulk1", "bulk2"]


def test_a_retried_prolific_approval_meets_an_approved_submission(
    world: dict[str, Any], prolific: ProlificStandIn
) -> None:
    p = prolific_participant(world, prolific, "AGAIN")
    with TestClient(create_app(world["settings"])) as client:
        review(client, p, decision="approve", bonus=0)
    # Approved on Prolific, but this run's answer was lost: the call is pending.
    session = world["session"]
    prolific_approval(session, p, "pending", attempts=1)
    prolific.submissions["SUBAGAIN"] = "APPROVED"
    assert payouts.send(session, prolific_platforms(prolific))["counts"] == {"sent": 1}
    assert [(c.status, c.attempts) for c in calls(world)] == [("sent", 2)]
    # Looked at first, not transitioned again.
    assert [(r.method, r.path) for r in prolific.requests] == [
        ("GET", "/api/v1/submissions/SUBAGAIN/")
    ]


# -- closing recruitment ---------------------------------------------------------------------


def test_closing_recruitment_expires_the_hit(
    world: dict[str, Any], stubbed: tuple[Any, Stubber]
) -> None:
    client_, stubber = stubbed
    finished(world)  # HIT1
    finished(world, mode="sandbox")  # not of the live endpoint
    platforms = Platforms(mturk=MTurk(client_, sandbox=False), mturk_hit_ids=["HITCONFIG"])
    for hit in ("HITCONFIG", "HIT1"):
        stubber.add_response(
            "update_expiration_for_hit", {}, {"HITId": hit, "ExpireAt": HIT_EXPIRED_AT}
        )
    with TestClient(create_app(world["settings"], platforms)) as client:
        out = client.post("/api/admin/recruitment", json={"open": False}, headers=AUTH)
        assert out.status_code == 200 and out.json()["open"] is False
        client.app.state.runtime.background.wait()
        stubber.assert_no_pending_responses()
        status = client.get("/api/admin/payouts", headers=AUTH).json()["status"]
        assert [(e["hit_id"], e["status"]) for e in status["hit_expiry"]] == [
            ("HIT1", "sent"),
            ("HITCONFIG", "sent"),
        ]
        # A failure is stored and shown on the overview; closing again retries.
        stubber.add_client_error(
            "update_expiration_for_hit",
            service_error_code="RequestError",
            service_message="Hit HITCONFIG does not exist.",
        )
        stubber.add_response("update_expiration_for_hit", {})
        out = client.post("/api/admin/recruitment", json={"open": False}, headers=AUTH)
        assert out.status_code == 200
        client.app.state.runtime.background.wait()
        stubber.assert_no_pending_responses()
        latest = client.get("/api/admin/payouts", headers=AUTH).json()["status"]["hit_expiry"]
        assert latest[1]["status"] == "failed" and "does not exist" in latest[1]["error"]
        client.cookies.clear()
        assert "does not exist" in overview_page(client)


def overview_page(client: TestClient) -> str:
    page = client.get("/admin/login")
    token = page.text.split('name="csrf" value="')[1].split('"')[0]
    client.post(
        "/admin/login",
        data={"password": STRONG["admin_password"], "csrf": token},
        follow_redirects=False,
    )
    return client.get("/admin").text


def test_reaching_the_targets_expires_the_hit_after_the_answer(
    database_url: str, tmp_path: Path, stimulus_bundle: Path, stubbed: tuple[Any, Stubber]
) -> None:
    """The participant whose completion closes recruitment gets the completion at once; the
    HIT expires after that answer's commit, in the background."""
    from tests.support.participant import Bot, backdate_consents, prepared_settings

    client_, stubber = stubbed
    settings = prepared_settings(database_url, tmp_path, stimulus_bundle)
    platforms = Platforms(mturk=MTurk(client_, sandbox=False))
    stubber.add_response(
        "update_expiration_for_hit", {}, {"HITId": "H1", "ExpireAt": HIT_EXPIRED_AT}
    )
    with TestClient(create_app(settings, platforms)) as client:
        headers = {"Authorization": f"Bearer {settings.admin_token}"}
        body = {"open": True, "target_per_condition": 1}
        assert client.post("/api/admin/recruitment", json=body, headers=headers).status_code == 200
        bots = [Bot(client, f"WTARGET{k}") for k in range(3)]
        for bot in bots:
            bot.start()
        backdate_consents(settings.resolved_database_url)  # targets count 5 minutes and more
        for bot in bots:
            bot.run()
        client.app.state.runtime.background.wait()
        stubber.assert_no_pending_responses()
        assert client.get("/api/admin/recruitment", headers=headers).json()["open"] is False


def test_a_failed_expiry_never_fails_the_participant(
    database_url: str, tmp_path: Path, stimulus_bundle: Path, stubbed: tuple[Any, Stubber]
) -> None:
    from tests.support.participant import Bot, backdate_consents, prepared_settings

    client_, stubber = stubbed
    settings = prepared_settings(database_url, tmp_path, stimulus_bundle)
    stubber.add_client_error("update_expiration_for_hit", service_error_code="ServiceFault")
    with TestClient(create_app(settings, Platforms(mturk=MTurk(client_, False)))) as client:
        headers = {"Authorization": f"Bearer {settings.admin_token}"}
        body = {"open": True, "target_per_condition": 1}
        client.post("/api/admin/recruitment", json=body, headers=headers)
        bots = [Bot(client, f"WFAIL{k}") for k in range(3)]
        for bot in bots:
            bot.start()
        backdate_consents(settings.resolved_database_url)
        for bot in bots:
            assert bot.run()["completion_code"]
        client.app.state.runtime.background.wait()
        stubber.assert_no_pending_responses()
        status = client.get("/api/admin/payouts", headers=headers).json()["status"]
        assert [e["status"] for e in status["hit_expiry"]] == ["failed"]


# -- the command -----------------------------------------------------------------------------


def run_cli(world: dict[str, Any], *args: str) -> subprocess.CompletedProcess[str]:
    settings = world["settings"]
    env = {k: v for k, v in os.environ.items() if not k.startswith("CALIB_") and "AWS" not in k}
    env.update(
        CALIB_DATABASE_URL=settings.resolved_database_url,
        CALIB_VAR_DIR=str(settings.var_dir),
        CALIB_SECRET_KEY=STRONG["secret_key"],
    )
    return subprocess.run(
        [sys.executable, "-m", "app", "payouts", *args],
        cwd=PROJECT_ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_the_payouts_command(world: dict[str, Any]) -> None:
    set_bonus_rule(world)
    p = finished(world, worker_id="WCLI")
    with TestClient(create_app(world["settings"])) as client:
        review(client, p, decision="approve")
    dry = run_cli(world, "--json")
    assert dry.returncode == 0, dry.stderr
    result = json.loads(dry.stdout)
    assert result["sent"] is False
    assert [(c["action"], c["amount"], c["state"]) for c in result["calls"]] == [
        ("approve", None, "to_send"),
        ("bonus", "0.60", "to_send"),
    ]
    assert "no MTurk credentials" in result["calls"][0]["note"]
    table = run_cli(world)
    assert table.returncode == 0, table.stderr
    lines = table.stdout.splitlines()
    assert lines[0].split()[:4] == ["participant", "platform", "mode", "action"]
    assert "WCLI" in lines[2] and "0.60" in lines[2]
    assert "dry run, nothing sent" in table.stdout
    # --send without credentials sends and stores nothing.
    sent = run_cli(world, "--send", "--json")
    assert json.loads(sent.stdout)["counts"] == {"skipped": 2}
    assert calls(world) == []
