"""Prolific's returned and timed-out submissions free their slot.

A participant who returns their Prolific submission, or whose submission times out, has
left the study as far as Prolific is concerned, and Prolific gives the place to someone
else. With Prolific credentials set, the server asks Prolific for the study's submissions
with status RETURNED or TIMED-OUT (``GET /api/v1/submissions/?study=...&status=...``,
every page) and marks each matching participant: a live Prolific run, not completed,
whose submission (the arrival's ``SESSION_ID``) and Prolific ID both match. The mark is
``slot_freed`` (the submission's status), the status ``abandoned`` and an event
``prolific_left``. From then on the participant does not count for assignment
(assignment.counted), so the condition's slot goes to the next arrival. Nothing they
answered is removed; if they come back their answers are still taken (the status goes back
to active), and the slot stays free, since Prolific will not count their submission.

When: at most once a minute per app, started by a live arrival, and only while some live
Prolific participant is still unfinished and unmarked. The check runs on the app's
background worker (app.runtime.Background): an arrival never waits for Prolific, and a
failed check is logged and tried again a minute later. The researcher can run it at once
and see what it found (``POST /api/admin/prolific/returns``).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import Connection, Engine, insert, select, update
from sqlalchemy.orm import Session

from app.db import write_transaction
from app.models import Event, Participant
from app.runtime import runtime_of
from app.services.recruitment.platforms import Platforms, Prolific

log = logging.getLogger("calib.prolific")

# The submission statuses that give the place back (Prolific's words).
LEFT = ("RETURNED", "TIMED-OUT")
EVERY_S = 60.0
PAGE_SIZE = 100
# A study of more than 100 pages of returned submissions is not a study; stop there.
MAX_PAGES = 100


@dataclass
class Check:
    """What one check asked and found."""

    studies: list[str] = field(default_factory=list)
    # The submissions Prolific listed as returned or timed out, per status.
    listed: dict[str, int] = field(default_factory=lambda: dict.fromkeys(LEFT, 0))
    # The participants marked by this check: (public id, submission status).
    freed: list[tuple[str, str]] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return {
            "studies": self.studies,
            "listed": self.listed,
            "freed": [{"participant_id": p, "slot_freed": s} for p, s in self.freed],
            "errors": self.errors,
        }


def note_arrival(db: Session | Connection) -> None:
    """A live arrival on ``db`` (a session or connection of an app): hand a check to the
    app's worker if one is due. Costs a dictionary lookup without Prolific credentials."""
    runtime = runtime_of(db)
    if runtime is None or runtime.platforms.prolific is None:
        return
    with runtime.lock:
        if time.monotonic() < runtime.prolific_due:
            return
        runtime.prolific_due = time.monotonic() + EVERY_S
    runtime.background.submit(_check_quietly, runtime.engine, runtime.platforms)


def _check_quietly(engine: Engine, platforms: Platforms) -> None:
    try:
        found = check(engine, platforms)
    except Exception:  # logged, and tried again at the next arrival that is due
        log.exception("checking Prolific's returned submissions failed")
        return
    for error in found.errors:
        log.warning("checking Prolific's returned submissions: %s", error)
    if found.freed:
        log.info("Prolific: %d returned or timed-out submissions freed a slot", len(found.freed))


def _unfinished(session: Session) -> list[tuple[int, str, str, str, str]]:
    """Live Prolific runs not completed and not yet marked: (id, public id, submission,
    worker key, study)."""
    rows = session.execute(
        select(
            Participant.id,
            Participant.public_id,
            Participant.assignment_id,
            Participant.worker_key,
            Participant.hit_id,
        ).where(
            Participant.source == "prolific",
            Participant.mode == "live",
            Participant.status != "completed",
            Participant.slot_freed.is_(None),
            Participant.assignment_id != "",
        )
    ).all()
    return [tuple(r) for r in rows]  # type: ignore[misc]


def _studies(configured: str, seen: Iterable[str]) -> list[str]:
    return list(dict.fromkeys([s for s in (configured, *sorted(set(seen))) if s]))


def check(engine: Engine, platforms: Platforms) -> Check:
    """Ask Prolific and mark the participants whose submission was returned or timed out."""
    found = Check()
    prolific = platforms.prolific
    if prolific is None:
        return found
    with Session(engine) as session:
        waiting = _unfinished(session)
        if not waiting:
            return found
        found.studies = _studies(platforms.prolific_study_id, (row[4] for row in waiting))
        left: dict[str, tuple[str, str]] = {}  # submission -> (status, Prolific id casefolded)
        for study in found.studies:
            for status in LEFT:
                listed, error = submissions(prolific, study, status)
                if error:
                    found.errors.append(f"study {study}, {status}: {error}")
                for item in listed:
                    # Only what Prolific says has left, whatever the filter did.
                    if str(item.get("status", "")).upper() != status or not item.get("id"):
                        continue
                    found.listed[status] += 1
                    who = item.get("participant_id") or item.get("participant") or ""
                    left[str(item["id"])] = (status, str(who).casefold())
        now = datetime.now(UTC)
        for pid, public_id, submission, worker_key, _study in waiting:
            if submission not in left:
                continue
            status, who = left[submission]
            if who and who != worker_key:
                continue  # a SESSION_ID another Prolific ID arrived with
            if _mark(session, pid, status, now):
                found.freed.append((public_id, status))
    return found


def _mark(session: Session, pid: int, status: str, now: datetime) -> bool:
    """Mark one participant, once (another worker's check may have marked them already)."""
    with write_transaction(session):
        result = session.execute(
            update(Participant)
            .where(
                Participant.id == pid,
                Participant.slot_freed.is_(None),
                Participant.status != "completed",
            )
            .values(slot_freed=status, status="abandoned")
            .execution_options(synchronize_session=False)
        )
        marked = result.rowcount == 1  # type: ignore[attr-defined]
        if marked:
            session.execute(
                insert(Event),
                [
                    {
                        "participant_id": pid,
                        "kind": "prolific_left",
                        "data": {"submission_status": status},
                        "created_at": now,
                    }
                ],
            )
    return marked


def submissions(prolific: Prolific, study: str, status: str) -> tuple[list[dict[str, Any]], str]:
    """Every submission of ``study`` that Prolific lists with ``status``, and an error
    ("" if none; what was listed before it is still given)."""
    items: list[dict[str, Any]] = []
    for page in range(1, MAX_PAGES + 1):
        outcome = prolific.list_submissions(study, status, page, PAGE_SIZE)
        if outcome.status != "sent" or outcome.response is None:
            return items, outcome.error or "no answer"
        results = outcome.response.get("results")
        if not isinstance(results, list):
            return items, "the answer has no results list"
        items += [r for r in results if isinstance(r, dict)]
        links = outcome.response.get("_links")
        following = (links or {}).get("next") if isinstance(links, dict) else None
        if isinstance(following, dict):
            following = following.get("href")
        if len(results) < PAGE_SIZE or (isinstance(links, dict) and not following):
            return items, ""
    return items, f"more than {MAX_PAGES} pages; the rest was not read"
