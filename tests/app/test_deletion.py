"""Deletion on request: participants who took the study over the participant API are
deleted through the admin API; every table, export and the analysis lose them, the
payout calls stay without identifiers, the audit keeps a keyed hash of the worker ID, and
the same worker arriving again is still refused. Bad requests delete nothing."""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.db import build_engine
from app.models import Deletion, Participant, PayoutCall
from app.services.participant.tokens import deleted_worker_hash
from app.services.review import exports
from app.services.review.deletion import PARTICIPANT_TABLES
from app.services.review.exports import pseudonym
from tests.support.participant import SECRET, Bot, client_for, prepared_settings

ADMIN = {"Authorization": "Bearer admin-token-0123456789-abcdefghijklmnop"}
TABLES = (*PARTICIPANT_TABLES, PayoutCall, Participant)


@pytest.fixture
def client(database_url: str, tmp_path: Path, stimulus_bundle: Path) -> Iterator[TestClient]:
    settings = prepared_settings(database_url, tmp_path / "var", stimulus_bundle)
    with client_for(settings) as client:
        client.database_url = database_url  # type: ignore[attr-defined]
        yield client


@contextmanager
def db(client: TestClient) -> Iterator[Session]:
    engine = build_engine(client.database_url)  # type: ignore[attr-defined]
    try:
        with Session(engine) as session:
            yield session
    finally:
        engine.dispose()


def rows_of(client: TestClient, participant_id: int | None = None) -> dict[str, int]:
    """Rows per table: all of them, or those of one participant (by internal id)."""
    with db(client) as session:
        counts = {}
        for table in TABLES:
            query = select(func.count()).select_from(table)
            if participant_id is not None:
                column = table.id if table is Participant else table.participant_id
                query = query.where(column == participant_id)
            counts[table.__tablename__] = int(session.scalar(query) or 0)
        return counts


def internal_id(client: TestClient, public_id: str) -> int:
    with db(client) as session:
        found = session.scalar(select(Participant.id).where(Participant.public_id == public_id))
        assert found is not None
        return found


def store_paid_bonus(client: TestClient, bot: Bot) -> int:
    """An MTurk bonus of 0.60 sent to the bot's worker, as a payout run stores it."""
    public_id = bot.session["participant_id"]
    assignment = f"A-{bot.worker_id}"
    with db(client) as session:
        call = PayoutCall(
            participant_id=internal_id(client, public_id),
            platform="mturk",
            action="bonus",
            request={
                "WorkerId": bot.worker_id,
                "BonusAmount": "0.60",
                "AssignmentId": assignment,
                "Reason": "Team bonus",
                "UniqueRequestToken": f"bonus-{public_id}-1",
            },
            unique_token=f"bonus-{public_id}-1",
            status="sent",
            response={"answer": {"AssignmentId": assignment}},
            error=f"an earlier attempt: assignment {assignment} was not ready",
            attempts=2,
            sent_at=datetime.now(UTC),
        )
        session.add(call)
        session.commit()
        return call.id


def export_texts(client: TestClient, identify: bool) -> dict[str, str]:
    """Every export table in both formats, and the archive's files, as text."""
    texts = {}
    flag = "true" if identify else "false"
    for table in exports.TABLES:
        for fmt in ("csv", "json"):
            answer = client.get(
                f"/api/admin/export?table={table}&format={fmt}&mode=all&identify={flag}",
                headers=ADMIN,
            )
            assert answer.status_code == 200, (table, answer.text)
            texts[f"{table}.{fmt}"] = answer.text
    archive = client.get(f"/api/admin/export/archive?mode=all&identify={flag}", headers=ADMIN)
    assert archive.status_code == 200
    with zipfile.ZipFile(io.BytesIO(archive.content)) as zipped:
        for name in zipped.namelist():
            texts[f"archive/{name}"] = zipped.read(name).decode()
    return texts


def holding(texts: dict[str, str], *needles: str) -> set[str]:
    return {name for name, text in texts.items() if any(n in text for n in needles)}


def n_participants(client: TestClient) -> int:
    answer = client.get("/api/admin/analysis", headers=ADMIN)
    assert answer.status_code == 200, answer.text
    return int(answer.json()["n_participants"])


def test_deleting_a_participant_removes_them_everywhere(client: TestClient) -> None:
    kept = [Bot(client, f"W-KEEP{i}") for i in range(2)]
    gone = Bot(client, "W-Gone")
    for bot in (*kept, gone):
        bot.run()
    public_id = gone.session["participant_id"]
    pid = internal_id(client, public_id)
    approved = client.post(
        f"/api/admin/participants/{public_id}/review", json={"decision": "approve"}, headers=ADMIN
    )
    assert approved.status_code == 200, approved.text
    call_id = store_paid_bonus(client, gone)
    worker_pseudonym = pseudonym(SECRET, gone.worker_id)

    mine = rows_of(client, pid)
    assert all(mine[t] > 0 for t in ("estimate", "demo_view", "game_move", "rating", "event"))
    assert mine["review"] == 1 and mine["demographics"] == 1 and mine["payout_call"] == 1
    everyone = rows_of(client)
    identified, pseudonymised = export_texts(client, True), export_texts(client, False)
    assert "participants.json" in holding(identified, gone.worker_id)
    assert "bonuses.csv" in holding(identified, gone.worker_id)
    assert "participants.json" in holding(pseudonymised, worker_pseudonym)
    assert "observations.csv" in holding(identified, public_id)
    assert n_participants(client) == 3
    assert gone.call("GET", "/api/session")["participant_id"] == public_id

    deleted = client.delete(f"/api/admin/participants/{public_id}", headers=ADMIN)
    assert deleted.status_code == 200, deleted.text
    (removed,) = deleted.json()["deleted"]
    assert removed["id"] == public_id
    expected = {t: n for t, n in mine.items() if t != "payout_call"}
    assert removed["rows"] == {**expected, "payout_call_kept": 1}
    assert removed["rows_removed"] == sum(expected.values())

    # Every table: none of the participant's rows; the others' rows all there.
    assert rows_of(client, pid) == dict.fromkeys(mine, 0)
    after = rows_of(client)
    assert after == {t: n - (0 if t == "payout_call" else mine[t]) for t, n in everyone.items()}
    # Every export and the archive, identified or not: not a trace of them.
    for identify in (True, False):
        texts = export_texts(client, identify)
        assert holding(texts, gone.worker_id, f"A-{gone.worker_id}", public_id) == set()
        assert holding(texts, worker_pseudonym) == set()
        assert holding(texts, kept[0].worker_id if identify else kept[0].session["participant_id"])
    # The analysis counts one fewer.
    assert n_participants(client) == 2
    # The payouts have nothing of theirs to send; the bonus sent stays counted.
    plan = client.get("/api/admin/payouts", headers=ADMIN).json()
    assert all(c["participant_id"] != public_id for c in plan["calls"])
    assert plan["status"]["calls"] == {"bonus": {"sent": 1}}

    with db(client) as session:
        audit = session.scalars(select(Deletion)).one()
        assert audit.worker_hash == deleted_worker_hash(SECRET, gone.worker_id)
        assert (audit.mode, audit.source, audit.status) == ("live", "mturk", "completed")
        assert audit.rows_removed == removed["rows_removed"]
        stored = json.dumps(
            {c.name: str(getattr(audit, c.key)) for c in Deletion.__table__.columns}
        )
        assert gone.worker_id.casefold() not in stored.casefold() and public_id not in stored
        # The money sent stays on record, without the participant's identifiers.
        call = session.get(PayoutCall, call_id)
        assert call is not None
        assert (call.participant_id, call.deletion_id) == (None, audit.id)
        assert (call.action, call.status, call.request["BonusAmount"]) == ("bonus", "sent", "0.60")
        record = json.dumps([call.request, call.response, call.error, call.unique_token])
        for identifier in (gone.worker_id, f"A-{gone.worker_id}", public_id):
            assert identifier not in record
    audit_api = client.get("/api/admin/deletions", headers=ADMIN).json()
    assert audit_api["total"] == 1 and audit_api["latest"][0]["rows_removed"] > 0
    assert gone.worker_id not in json.dumps(audit_api)

    # Their token opens nothing; arriving again, in any case of the ID, is refused.
    gone.call("GET", "/api/session", expect=401)
    for worker in ("W-Gone", "w-gone"):
        again = Bot(client, worker)
        refused = again.start(expect=409)
        assert "only once" in refused["detail"]
    assert rows_of(client) == after
    # Deleting again: the participant is unknown.
    assert client.delete(f"/api/admin/participants/{public_id}", headers=ADMIN).status_code == 404
    # The others go on as before.
    assert kept[0].call("GET", "/api/session")["status"] == "completed"


def test_deleting_by_worker_id_and_bad_requests(client: TestClient) -> None:
    finished = Bot(client, "W-Finished")
    finished.run()
    halfway = Bot(client, "W-Halfway")
    halfway.start()
    before = rows_of(client)

    # An unknown worker, an empty or oversized ID, no credentials, no CSRF header: 4xx,
    # and nothing deleted.
    unknown = client.post("/api/admin/deletions", json={"worker_id": "W-NOBODY"}, headers=ADMIN)
    assert unknown.status_code == 404 and "W-NOBODY" in unknown.json()["detail"]
    for body in ({}, {"worker_id": ""}, {"worker_id": "   "}, {"worker_id": "x" * 201}):
        answer = client.post("/api/admin/deletions", json=body, headers=ADMIN)
        assert answer.status_code == 422, body
        assert answer.json()["detail"][0]["loc"] == ["body", "worker_id"]
    assert client.post("/api/admin/deletions", json={"worker_id": "W-Halfway"}).status_code == 401
    assert (
        client.delete(f"/api/admin/participants/{halfway.session['participant_id']}").status_code
        == 401
    )
    assert client.delete("/api/admin/participants/no-such-id", headers=ADMIN).status_code == 404
    page = client.get("/admin/login")
    token = page.text.split('name="csrf" value="')[1].split('"')[0]
    client.post(
        "/admin/login",
        data={"password": "admin-password-xyz", "csrf": token},
        follow_redirects=False,
    )
    no_csrf = client.post("/api/admin/deletions", json={"worker_id": "W-Halfway"})
    assert no_csrf.status_code == 403
    client.cookies.clear()
    assert rows_of(client) == before

    # By worker ID, compared casefolded: a participant still on their way goes too.
    out = client.post("/api/admin/deletions", json={"worker_id": "w-halfway"}, headers=ADMIN)
    assert out.status_code == 200, out.text
    (removed,) = out.json()["deleted"]
    assert removed["id"] == halfway.session["participant_id"]
    assert rows_of(client)["participant"] == before["participant"] - 1
    halfway.call("GET", "/api/session", expect=401)
    Bot(client, "W-HALFWAY").start(expect=409)
    with db(client) as session:
        audit = session.scalars(select(Deletion)).one()
        assert (audit.status, audit.requested_by) == ("active", "worker_id")
    assert finished.call("GET", "/api/session")["status"] == "completed"


def test_a_call_being_sent_holds_the_deletion_back(client: TestClient) -> None:
    bot = Bot(client, "W-Paying")
    bot.run()
    call_id = store_paid_bonus(client, bot)
    with db(client) as session:
        call = session.get(PayoutCall, call_id)
        assert call is not None
        call.status = "pending"
        call.lease_owner = "another-run"
        call.lease_expires_at = datetime.now(UTC) + timedelta(minutes=5)
        session.commit()
    before = rows_of(client)
    out = client.delete(f"/api/admin/participants/{bot.session['participant_id']}", headers=ADMIN)
    assert out.status_code == 409 and "being sent" in out.json()["detail"]
    assert rows_of(client) == before
    assert bot.call("GET", "/api/session")["status"] == "completed"
    # Once the call is answered, the deletion goes through.
    with db(client) as session:
        call = session.get(PayoutCall, call_id)
        assert call is not None
        call.status, call.lease_owner, call.lease_expires_at = "sent", None, None
        session.commit()
    out = client.delete(f"/api/admin/participants/{bot.session['participant_id']}", headers=ADMIN)
    assert out.status_code == 200, out.text


def test_a_kept_call_loses_the_identifiers_and_keeps_the_amounts() -> None:
    from app.services.review.deletion import _redact

    worker, submission = "5f1e2d3c4b5a69788796a5b4", "SUB-65a1b2c3d4"
    call = {
        "study_id": "STUDY1",
        "csv_bonuses": f"{worker},0.61\n",
        "answer": [{"id": submission, "status": "APPROVED"}, 1.5, None],
    }
    assert _redact(call, [worker, submission, "1"]) == {
        "study_id": "STUDY1",
        "csv_bonuses": "[deleted],0.61\n",
        "answer": [{"id": "[deleted]", "status": "APPROVED"}, 1.5, None],
    }
    # A short ID goes where it is the whole text, never from inside another.
    assert _redact(["1", "0.61", "A1"], ["1"]) == ["[deleted]", "0.61", "A1"]
