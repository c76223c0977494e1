"""The bulk review (``POST /api/admin/review``): the single review's rules on every listed
participant, all or none, and the batch's payouts through the stand-ins for MTurk and
Prolific over real HTTP, sent once however often the batch is sent again."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import Any

from fastapi.testclient import TestClient
from sqlalchemy import func, select

from app.main import create_app
from app.models import Event, Participant, PayoutCall, Review, Study
from app.services.recruitment.platforms import MTurk, Platforms, Prolific
from tests.app.admin_factory import (
    AUTH,
    BEST_GAME,
    STRONG,
    RobotAnswers,
    add_participant,
    reachable_queries,
)
from tests.support.mturk import MTurkStandIn, mturk_client
from tests.support.prolific import ProlificStandIn


def set_money_rule(world: dict[str, Any], reward: float = 2.0) -> None:
    """0.10 per point of game reward, at most 1.00, and a base reward of ``reward``."""
    session = world["session"]
    study = session.get(Study, 1)
    study.config = {
        "bonus": {
            "per_point": 0.10,
            "currency": "USD",
            "max": 1.00,
            "reason": "Team bonus",
            "reward": reward,
        }
    }
    session.commit()


def finished(world: dict[str, Any], **kwargs: Any) -> Participant:
    """A completed participant whose three games scored +2 each (a 0.60 bonus by the rule)."""
    stimulus_set = world["set"]
    robots = {
        r: RobotAnswers(selected=reachable_queries(stimulus_set, r)[:2], moves=BEST_GAME)
        for r in ("A", "B", "C")
    }
    return add_participant(world["session"], stimulus_set, robots=robots, **kwargs)


def on_mturk(world: dict[str, Any], mturk: MTurkStandIn, worker: str) -> Participant:
    p = finished(world, worker_id=worker)
    mturk.assignments[p.assignment_id] = "Submitted"
    return p


def on_prolific(world: dict[str, Any], prolific: ProlificStandIn, name: str) -> Participant:
    p = finished(world, worker_id=f"PID{name}")
    p.source, p.assignment_id, p.hit_id = "prolific", f"SUB{name}", "STUDY1"
    world["session"].commit()
    prolific.submissions[p.assignment_id] = "AWAITING REVIEW"
    return p


def platforms_of(mturk: MTurkStandIn, prolific: ProlificStandIn) -> Platforms:
    return Platforms(
        mturk=MTurk(mturk_client(mturk.url), sandbox=False),
        prolific=Prolific(prolific.url, prolific.token, "STUDY-DEFAULT"),
    )


def bulk(client: TestClient, ids: list[str], **body: Any) -> Any:
    return client.post("/api/admin/review", json={"participant_ids": ids, **body}, headers=AUTH)


def stored(world: dict[str, Any]) -> dict[str, int]:
    session = world["session"]
    session.rollback()  # a fresh snapshot: the server's commits since
    return {
        "reviews": session.scalar(select(func.count()).select_from(Review)) or 0,
        "calls": session.scalar(select(func.count()).select_from(PayoutCall)) or 0,
        "reviewed_events": session.scalar(
            select(func.count()).select_from(Event).where(Event.kind == "reviewed")
        )
        or 0,
    }


def test_bulk_approval_pays_each_once(
    world: dict[str, Any], mturk: MTurkStandIn, prolific: ProlificStandIn
) -> None:
    set_money_rule(world)
    people = [on_mturk(world, mturk, "WONE"), on_mturk(world, mturk, "WTWO")]
    people.append(on_prolific(world, prolific, "THREE"))
    ids = [p.public_id for p in people]
    app = create_app(world["settings"], platforms=platforms_of(mturk, prolific))
    with TestClient(app) as client:
        # The confirmation's figures: three rewards of 2.00 and three bonuses of 0.60.
        preview = bulk(client, ids, decision="approve", dry_run=True)
        assert preview.status_code == 200, preview.text
        assert preview.json()["totals"] == {
            "participants": 3,
            "to_pay": 3,
            "reward": "6.00",
            "bonus": "1.80",
            "total": "7.80",
            "currency": "USD",
        }
        assert [r["id"] for r in preview.json()["results"]] == ids
        assert all(r["calls"] == [] for r in preview.json()["results"])
        assert stored(world) == {"reviews": 0, "calls": 0, "reviewed_events": 0}
        assert mturk.operations == [] and prolific.requests == []

        sent = bulk(client, ids, decision="approve", send=True)
        assert sent.status_code == 200, sent.text
        answer = sent.json()
        assert answer["sent"] is True
        assert [r["state"] for r in answer["results"]] == ["recorded"] * 3
        for result in answer["results"]:
            assert {c["action"]: c["state"] for c in result["calls"]} == {
                "approve": "sent",
                "bonus": "sent",
            }
        assert mturk.assignments == {"ASSIGN-WONE": "Approved", "ASSIGN-WTWO": "Approved"}
        assert sorted((b["WorkerId"], b["BonusAmount"]) for b in mturk.bonuses) == [
            ("WONE", "0.60"),
            ("WTWO", "0.60"),
        ]
        assert prolific.submissions == {"SUBTHREE": "APPROVED"}
        assert prolific.paid == {"bulk1": 1}
        assert stored(world) == {"reviews": 3, "calls": 6, "reviewed_events": 3}

        # The same batch again (a second click, a retry after a lost answer): every
        # decision is unchanged, nothing is stored, nothing is sent, nothing is due.
        operations, requests = len(mturk.operations), len(prolific.requests)
        again = bulk(client, ids, decision="approve", send=True)
        assert again.status_code == 200, again.text
        assert [r["state"] for r in again.json()["results"]] == ["unchanged"] * 3
        assert again.json()["totals"]["to_pay"] == 0
        assert again.json()["totals"]["total"] == "0.00"
        assert len(mturk.operations) == operations and len(prolific.requests) == requests
        assert stored(world) == {"reviews": 3, "calls": 6, "reviewed_events": 3}
        assert len(mturk.bonuses) == 2 and prolific.paid == {"bulk1": 1}

        # Another decision on a participant whose approval was sent is refused, naming it.
        changed = bulk(client, ids[:1], decision="reject", reason="Too fast")
        assert changed.status_code == 422
        assert changed.json()["detail"][0]["input"] == ids[0]
        assert "already sent" in changed.json()["detail"][0]["msg"]


def test_one_bad_id_changes_none(
    world: dict[str, Any], mturk: MTurkStandIn, prolific: ProlificStandIn
) -> None:
    set_money_rule(world)
    good = [on_mturk(world, mturk, f"WGOOD{i}") for i in range(3)]
    unfinished = add_participant(world["session"], world["set"], status="active")
    ids = [p.public_id for p in good]
    app = create_app(world["settings"], platforms=platforms_of(mturk, prolific))
    with TestClient(app) as client:
        for listed, bad_at, why in (
            ([*ids[:2], "no-such-participant", ids[2]], 2, "unknown participant"),
            ([ids[0], unfinished.public_id, ids[1]], 1, "has not finished"),
            ([ids[0], ids[1], ids[0]], 2, "listed more than once"),
        ):
            for send in (False, True):
                out = bulk(client, listed, decision="approve", send=send)
                assert out.status_code == 422, out.text
                detail = out.json()["detail"]
                assert [d["loc"] for d in detail] == [["body", "participant_ids", bad_at]]
                assert detail[0]["input"] == listed[bad_at]
                assert why in detail[0]["msg"]
                assert stored(world) == {"reviews": 0, "calls": 0, "reviewed_events": 0}
        # Every bad id is named at once.
        out = bulk(client, ["nobody", ids[0], unfinished.public_id], decision="approve")
        assert [d["input"] for d in out.json()["detail"]] == ["nobody", unfinished.public_id]
        # The single review's value rules, with the single review's messages.
        for body, field in (
            ({"decision": "reject"}, "reason"),
            ({"decision": "reject", "reason": "no", "bonus": 0.5}, "bonus"),
            ({"decision": "approve", "bonus": 1.5}, "bonus"),
            ({"decision": "maybe"}, "decision"),
        ):
            out = bulk(client, ids, **body)
            assert out.status_code == 422, body
            assert out.json()["detail"][0]["loc"][:2] == ["body", field]
        for listed in ([], ["x\x00y"], "not a list", [""]):
            out = client.post(
                "/api/admin/review",
                json={"participant_ids": listed, "decision": "approve"},
                headers=AUTH,
            )
            assert out.status_code == 422, listed
            assert out.json()["detail"][0]["loc"][:2] == ["body", "participant_ids"]
        assert stored(world) == {"reviews": 0, "calls": 0, "reviewed_events": 0}
        assert mturk.operations == []

        # Without credentials: 401; with the dashboard's session but no CSRF header: 403.
        assert client.post("/api/admin/review", json={}).status_code == 401
        login_page = client.get("/admin/login")
        token = login_page.text.split('name="csrf" value="')[1].split('"')[0]
        login = client.post(
            "/admin/login",
            data={"password": STRONG["admin_password"], "csrf": token},
            follow_redirects=False,
        )
        assert login.status_code == 303
        refused = client.post(
            "/api/admin/review", json={"participant_ids": ids, "decision": "approve"}
        )
        assert refused.status_code == 403
        assert stored(world)["reviews"] == 0


def test_a_payout_failing_mid_batch_keeps_the_decisions(
    world: dict[str, Any], mturk: MTurkStandIn, prolific: ProlificStandIn
) -> None:
    """MTurk refuses one approval of the batch: every decision is stored, the others are
    paid, and the refused one is sent by the next run (the overview's button)."""
    set_money_rule(world)
    first = on_mturk(world, mturk, "WFIRST")
    missing = finished(world, worker_id="WMISSING")  # MTurk does not know its assignment
    last = on_mturk(world, mturk, "WLAST")
    ids = [first.public_id, missing.public_id, last.public_id]
    app = create_app(world["settings"], platforms=platforms_of(mturk, prolific))
    with TestClient(app) as client:
        out = bulk(client, ids, decision="reject", reason="Answered at random", send=True)
        assert out.status_code == 200, out.text
        states = {r["worker_id"]: [c["state"] for c in r["calls"]] for r in out.json()["results"]}
        assert states == {"WFIRST": ["sent"], "WMISSING": ["failed"], "WLAST": ["sent"]}
        assert all(r["state"] == "recorded" for r in out.json()["results"])
        assert out.json()["totals"]["total"] == "0.00"  # a rejection pays nothing
        assert stored(world)["reviews"] == 3
        assert mturk.assignments == {"ASSIGN-WFIRST": "Rejected", "ASSIGN-WLAST": "Rejected"}

        mturk.assignments[missing.assignment_id] = "Submitted"
        rerun = client.post("/api/admin/payouts", json={"send": True}, headers=AUTH)
        assert rerun.status_code == 200, rerun.text
        assert mturk.assignments[missing.assignment_id] == "Rejected"
        rejections = [b["AssignmentId"] for b in mturk.calls("RejectAssignment")]
        assert rejections.count("ASSIGN-WFIRST") == 1 and rejections.count("ASSIGN-WLAST") == 1


def test_without_send_the_batch_waits_for_the_payouts_run(
    world: dict[str, Any], mturk: MTurkStandIn, prolific: ProlificStandIn
) -> None:
    set_money_rule(world, reward=0)
    people = [on_mturk(world, mturk, "WA"), on_mturk(world, mturk, "WB")]
    app = create_app(world["settings"], platforms=platforms_of(mturk, prolific))
    with TestClient(app) as client:
        out = bulk(client, [p.public_id for p in people], decision="approve", bonus=0.25)
        assert out.status_code == 200, out.text
        assert out.json()["sent"] is False
        assert out.json()["totals"] == {
            "participants": 2,
            "to_pay": 2,
            "reward": "0.00",
            "bonus": "0.50",
            "total": "0.50",
            "currency": "USD",
        }
        for result in out.json()["results"]:
            assert result["bonus_from_rule"] is False
            assert {c["action"]: c["state"] for c in result["calls"]} == {
                "approve": "to_send",
                "bonus": "to_send",
            }
        assert mturk.operations == [] and stored(world)["calls"] == 0
        # Until it is sent, a decision may change, in bulk as alone.
        out = bulk(client, [people[0].public_id], decision="reject", reason="Too fast")
        assert out.status_code == 200 and out.json()["results"][0]["state"] == "recorded"
        detail = client.get(f"/api/admin/participants/{people[0].public_id}", headers=AUTH)
        assert detail.json()["review"]["decision"] == "reject"


def test_two_clicks_at_once_pay_each_once(
    world: dict[str, Any], mturk: MTurkStandIn, prolific: ProlificStandIn
) -> None:
    """The same batch sent twice at once, through two apps (two server workers) on one
    database, to a slow MTurk: every approval and bonus is sent once."""
    set_money_rule(world)
    people = [on_mturk(world, mturk, f"WTWICE{i}") for i in range(3)]
    ids = [p.public_id for p in people]
    mturk.delay = 0.2
    apps = [
        create_app(world["settings"], platforms=platforms_of(mturk, prolific)) for _ in range(2)
    ]
    with TestClient(apps[0]) as first, TestClient(apps[1]) as second:
        with ThreadPoolExecutor(2) as pool:
            answers = list(
                pool.map(lambda c: bulk(c, ids, decision="approve", send=True), (first, second))
            )
        assert [a.status_code for a in answers] == [200, 200], [a.text for a in answers]
        # Afterwards, a run finishes whatever either click left to the other.
        assert bulk(first, ids, decision="approve", send=True).status_code == 200
    approvals = [b["AssignmentId"] for b in mturk.calls("ApproveAssignment")]
    assert sorted(approvals) == sorted(p.assignment_id for p in people)
    assert sorted(b["WorkerId"] for b in mturk.bonuses) == [f"WTWICE{i}" for i in range(3)]
    assert set(mturk.assignments.values()) == {"Approved"}
    assert stored(world) == {"reviews": 3, "calls": 6, "reviewed_events": 3}
