"""With Prolific credentials, a returned or timed-out submission frees its participant's
condition slot (app/services/recruitment/prolific_returns.py): live arrivals start the check in the
background, the researcher can run it at once, and only what Prolific says has left is
marked. Against the Prolific stand-in over real HTTP, on the test database."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from app.services.recruitment import prolific_returns
from tests.support.participant import (
    Bot,
    client_for,
    events_of,
    participants_by_worker,
    prepared_settings,
)
from tests.support.prolific import ProlificStandIn

AUTH = {"Authorization": "Bearer admin-token-0123456789-abcdefghijklmnop"}
STUDY = "H1"  # the Bot's STUDY_ID (its hit_id); its SESSION_ID is A-{worker}


@pytest.fixture
def client(
    database_url: str, tmp_path: Path, stimulus_bundle: Path, prolific: ProlificStandIn
) -> Iterator[TestClient]:
    settings = prepared_settings(
        database_url,
        tmp_path / "var",
        stimulus_bundle,
        prolific_token=prolific.token,
        prolific_api_url=prolific.url,
        prolific_study_id=STUDY,
    )
    with client_for(settings) as client:
        yield client


def settle(client: TestClient) -> None:
    """Wait for the checks that arrivals handed to the app's background worker."""
    client.app.state.runtime.background.wait(30)


def arrive(client: TestClient, prolific: ProlificStandIn, worker: str) -> Bot:
    """A live Prolific arrival whose submission is ACTIVE (the first arrival's check in the
    background has finished when this returns)."""
    prolific.add_submission(f"A-{worker}", worker, STUDY, "ACTIVE")
    bot = Bot(client, worker, source="prolific")
    bot.start()
    settle(client)
    return bot


def check_now(client: TestClient) -> dict[str, Any]:
    response = client.post("/api/admin/prolific/returns", headers=AUTH)
    assert response.status_code == 200, response.text
    return dict(response.json())


def test_a_returned_submission_frees_its_slot_for_the_next_arrival(
    client: TestClient, prolific: ProlificStandIn, database_url: str
) -> None:
    # Five arrivals over three conditions: two, two and one.
    for k in range(5):
        arrive(client, prolific, f"PID{k}")
    by_worker = participants_by_worker(database_url)
    conditions = [p.condition for p in by_worker.values()]
    counts = {c: conditions.count(c) for c in set(conditions)}
    assert sorted(counts.values()) == [1, 2, 2], counts
    fewest = min(counts, key=lambda c: counts[c])
    full = sorted(c for c in counts if counts[c] == 2)[0]
    # Both participants of one full condition give up on Prolific: one returns, one times out.
    gone = sorted(w for w, p in by_worker.items() if p.condition == full)
    prolific.submissions[f"A-{gone[0]}"] = "RETURNED"
    prolific.submissions[f"A-{gone[1]}"] = "TIMED-OUT"

    found = check_now(client)
    assert found["studies"] == [STUDY]
    assert found["listed"] == {"RETURNED": 1, "TIMED-OUT": 1}
    freed = {f["slot_freed"]: f["participant_id"] for f in found["freed"]}
    after = participants_by_worker(database_url)
    assert freed == {
        "RETURNED": after[gone[0]].public_id,
        "TIMED-OUT": after[gone[1]].public_id,
    }
    for worker, status in zip(gone, ("RETURNED", "TIMED-OUT"), strict=True):
        assert (after[worker].status, after[worker].slot_freed) == ("abandoned", status)
    assert sorted(
        e.data["submission_status"] for e in events_of(database_url, "prolific_left")
    ) == [
        "RETURNED",
        "TIMED-OUT",
    ]
    # The freed condition now has no one: the next arrival goes there, not to the one
    # that had a single participant (where it would go if the two still held their slots).
    arrive(client, prolific, "PIDNEXT")
    assert participants_by_worker(database_url)["PIDNEXT"].condition == full != fewest

    # Checking again marks no one twice.
    again = check_now(client)
    assert again["freed"] == [] and len(events_of(database_url, "prolific_left")) == 2


def test_a_participant_who_comes_back_is_still_heard_but_holds_no_slot(
    client: TestClient, prolific: ProlificStandIn, database_url: str
) -> None:
    bots = {f"PIDB{k}": arrive(client, prolific, f"PIDB{k}") for k in range(4)}
    by_worker = participants_by_worker(database_url)
    conditions = [p.condition for p in by_worker.values()]
    full = next(c for c in conditions if conditions.count(c) == 2)
    gone = sorted(w for w, p in by_worker.items() if p.condition == full)
    for worker in gone:
        prolific.submissions[f"A-{worker}"] = "RETURNED"
    assert len(check_now(client)["freed"]) == 2
    # One of them comes back: their request is answered and they are active again, still
    # marked; nothing they stored is gone.
    session = bots[gone[0]].call("GET", "/api/session")
    assert session["status"] == "active" and session["step"]["kind"] == "instructions"
    back = participants_by_worker(database_url)[gone[0]]
    assert (back.status, back.slot_freed) == ("active", "RETURNED")
    assert [e.participant_id for e in events_of(database_url, "resumed")] == [back.id]
    # Their condition counts no one: the next arrival goes there (with both still holding
    # slots it would go to one of the other two).
    arrive(client, prolific, "PIDAFTER")
    assert participants_by_worker(database_url)["PIDAFTER"].condition == full


def test_only_what_prolific_says_has_left_is_marked(
    client: TestClient, prolific: ProlificStandIn, database_url: str
) -> None:
    arrive(client, prolific, "PIDSTAYS")
    arrive(client, prolific, "PIDOTHER")
    done = Bot(client, "PIDDONE", source="prolific")
    done.run()
    prolific.add_submission("A-PIDDONE", "PIDDONE", STUDY, "RETURNED")
    # A listing that ignores the status filter answers an ACTIVE submission too.
    prolific.ignore_status_filter = True
    # A returned submission whose Prolific ID is not the one that arrived with it.
    prolific.people["A-PIDOTHER"] = ("SOMEONEELSE", STUDY)
    prolific.submissions["A-PIDOTHER"] = "RETURNED"
    found = check_now(client)
    assert found["freed"] == [], found
    after = participants_by_worker(database_url)
    assert {w: (p.status, p.slot_freed) for w, p in after.items()} == {
        "PIDSTAYS": ("active", None),
        "PIDOTHER": ("active", None),
        "PIDDONE": ("completed", None),
    }


def test_every_page_of_the_listing_is_read(
    client: TestClient,
    prolific: ProlificStandIn,
    database_url: str,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(prolific_returns, "PAGE_SIZE", 2)
    for k in range(5):
        arrive(client, prolific, f"PIDPAGE{k}")
        prolific.submissions[f"A-PIDPAGE{k}"] = "RETURNED"
    before = len(prolific.requests)
    found = check_now(client)
    assert found["listed"]["RETURNED"] == 5 and len(found["freed"]) == 5
    listings = [
        r.path for r in prolific.requests[before:] if r.path.startswith("/api/v1/submissions/?")
    ]
    assert sum("status=RETURNED" in p for p in listings) == 3  # pages of 2, 2 and 1
    assert all(p.slot_freed == "RETURNED" for p in participants_by_worker(database_url).values())


def test_a_failed_listing_is_reported_and_marks_nothing(
    client: TestClient, prolific: ProlificStandIn, database_url: str
) -> None:
    arrive(client, prolific, "PIDWAIT")
    prolific.submissions["A-PIDWAIT"] = "RETURNED"
    prolific.list_failures = [503, 503]
    found = check_now(client)
    assert found["freed"] == [] and len(found["errors"]) == 2, found
    assert "HTTP 503" in found["errors"][0] and "RETURNED" in found["errors"][0]
    assert participants_by_worker(database_url)["PIDWAIT"].slot_freed is None
    # Once Prolific answers again, the next check frees the slot.
    assert len(check_now(client)["freed"]) == 1


def test_live_arrivals_start_the_check_in_the_background(
    client: TestClient,
    prolific: ProlificStandIn,
    database_url: str,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(prolific_returns, "EVERY_S", 0.0)
    arrive(client, prolific, "PIDFIRST")
    prolific.submissions["A-PIDFIRST"] = "TIMED-OUT"
    arrive(client, prolific, "PIDSECOND")  # this arrival's check sees the timed-out one
    deadline = time.monotonic() + 20
    while participants_by_worker(database_url)["PIDFIRST"].slot_freed is None:
        assert time.monotonic() < deadline, "the background check never marked PIDFIRST"
        time.sleep(0.05)
    assert participants_by_worker(database_url)["PIDFIRST"].status == "abandoned"
    assert participants_by_worker(database_url)["PIDSECOND"].slot_freed is None


def test_checks_are_at_most_once_a_minute_and_only_for_live_arrivals(
    client: TestClient, prolific: ProlificStandIn
) -> None:
    def listings() -> int:
        return sum(r.path.startswith("/api/v1/submissions/?") for r in prolific.requests)

    Bot(client, "PIDDEBUG", mode="debug", source="prolific").start()
    time.sleep(0.3)
    assert listings() == 0  # a pilot's arrival asks Prolific nothing
    for k in range(4):
        arrive(client, prolific, f"PIDBURST{k}")
    deadline = time.monotonic() + 20
    while listings() < 2:  # one check: RETURNED and TIMED-OUT
        assert time.monotonic() < deadline
        time.sleep(0.05)
    time.sleep(0.5)
    assert listings() == 2


def test_without_credentials_the_check_is_refused_and_arrivals_ask_nothing(
    database_url: str, tmp_path: Path, stimulus_bundle: Path, prolific: ProlificStandIn
) -> None:
    settings = prepared_settings(database_url, tmp_path / "var", stimulus_bundle)
    with client_for(settings) as client:
        Bot(client, "PIDNOCREDS", source="prolific").start()
        response = client.post("/api/admin/prolific/returns", headers=AUTH)
        assert response.status_code == 409 and "CALIB_PROLIFIC_TOKEN" in response.text
        assert client.post("/api/admin/prolific/returns").status_code == 401
    assert prolific.requests == []
