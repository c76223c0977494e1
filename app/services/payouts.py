"""Sending the researcher's decisions to the platforms: approve or reject each reviewed
participant's assignment (MTurk) or submission (Prolific), then pay the bonus.

Every call is stored in ``payout_call`` and committed *before* it is sent, then marked
``sent`` or ``failed`` with the platform's answer. Running again sends nothing twice:

- a call already ``sent`` is skipped;
- a call left ``pending`` (the process died, or no answer came back) is sent again as it
  was stored: MTurk's bonus with the same ``UniqueRequestToken`` (MTurk refuses a used
  token, which means the first one was paid; after 24 hours, when MTurk forgets the
  token, the assignment's bonuses are listed first), an approval or rejection that meets
  an assignment or submission already in that state counts as sent;
- a Prolific bonus keeps its bulk payment's id once it is set up, so a retry pays that
  one; Prolific pays a bulk again if asked again, so a pay request whose answer never came
  back is not sent again (``unconfirmed``) unless the researcher, having checked on
  Prolific, asks for it (``repay_unconfirmed``);
- a call the platform refused (``failed``) is sent again on the next run, same token.

Who goes where: source ``mturk`` to MTurk, ``prolific`` to Prolific, ``direct`` nowhere.
Debug runs are never sent anywhere; sandbox runs only to MTurk's sandbox endpoint, when
``CALIB_MTURK_SANDBOX`` is on, and live runs only to the live endpoints (so with the
sandbox on, live MTurk participants wait).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.db import write_transaction
from app.models import Participant, PayoutCall, Review
from app.services.platforms import Outcome, Platforms
from app.services.review import amount_text, study_bonus_rule

log = logging.getLogger("calib.payouts")

# MTurk remembers a UniqueRequestToken for 24 hours.
MTURK_TOKEN_LIFETIME = timedelta(hours=24)
MAX_FEEDBACK = 1024  # MTurk's RequesterFeedback
# One run at a time in a process (the stored calls keep runs of several processes apart).
_RUN_LOCK = threading.Lock()


class PayoutsBusy(RuntimeError):
    """Another run is sending in this process."""


@dataclass
class Planned:
    """One call the run would make (or a participant it leaves out, with why)."""

    participant_id: str
    platform: str
    action: str
    worker_id: str
    assignment_id: str
    amount: str | None
    # to_send | retry | sent | unconfirmed | skipped
    state: str
    note: str = ""
    call_id: int | None = None
    mode: str = "live"

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _route(p: Participant, platforms: Platforms) -> tuple[str, str]:
    """(platform, why not) for a participant: why not is "" when its calls can go."""
    if p.source not in ("mturk", "prolific"):
        return p.source, f"{p.source} participant: no platform to send to"
    if p.mode == "debug":
        return p.source, "debug run: never sent to a platform"
    if (p.completion_code or "").startswith("TEST-") and p.mode == "live":
        return p.source, "a TEST- completion code: never paid live"
    if p.source == "prolific":
        if p.mode != "live":
            return p.source, f"{p.mode} run: Prolific has no sandbox"
        return p.source, ""
    if p.mode == "sandbox" and not platforms.mturk_sandbox:
        return p.source, "sandbox run: sent only with CALIB_MTURK_SANDBOX on"
    if p.mode == "live" and platforms.mturk_sandbox:
        return p.source, "live run: not sent while CALIB_MTURK_SANDBOX is on"
    return p.source, ""


def _credentials(platform: str, platforms: Platforms) -> str:
    if platform == "mturk" and platforms.mturk is None:
        return "no MTurk credentials (CALIB_MTURK_ACCESS_KEY_ID, CALIB_MTURK_SECRET_ACCESS_KEY)"
    if platform == "prolific" and platforms.prolific is None:
        return "no Prolific token (CALIB_PROLIFIC_TOKEN)"
    return ""


def _request(
    p: Participant, review: Review, action: str, platforms: Platforms, bonus_reason: str
) -> dict[str, Any]:
    amount = amount_text(review.bonus_cents)
    if p.source == "mturk":
        if action == "approve":
            request: dict[str, Any] = {"AssignmentId": p.assignment_id}
            if review.reason:
                request["RequesterFeedback"] = review.reason[:MAX_FEEDBACK]
            return request
        if action == "reject":
            return {
                "AssignmentId": p.assignment_id,
                "RequesterFeedback": (review.reason or "")[:MAX_FEEDBACK],
            }
        return {
            "WorkerId": p.worker_id,
            "BonusAmount": amount,
            "AssignmentId": p.assignment_id,
            "Reason": bonus_reason,
        }
    if action == "approve":
        return {"submission_id": p.assignment_id, "body": {"action": "APPROVE"}}
    if action == "reject":
        return {
            "submission_id": p.assignment_id,
            "body": {
                "action": "REJECT",
                "message": review.reason or "",
                "rejection_category": "OTHER",
            },
        }
    return {
        "study_id": p.hit_id or platforms.prolific_study_id,
        "csv_bonuses": f"{p.worker_id},{amount}\n",
    }


def _actions(review: Review) -> list[str]:
    if review.decision == "reject":
        return ["reject"]
    return ["approve", "bonus"] if review.bonus_cents > 0 else ["approve"]


@dataclass
class _Item:
    planned: Planned
    participant: Participant
    review: Review
    call: PayoutCall | None
    request: dict[str, Any]
    token: str


def _items(session: Session, platforms: Platforms) -> list[_Item]:
    rule = study_bonus_rule(session)
    rows = session.execute(
        select(Participant, Review)
        .join(Review, Review.participant_id == Participant.id)
        .order_by(Participant.id)
    ).all()
    calls: dict[tuple[int, str], list[PayoutCall]] = {}
    ids = [p.id for p, _r in rows]
    for chunk in (ids[i : i + 500] for i in range(0, len(ids), 500)):
        for stored in session.scalars(
            select(PayoutCall).where(PayoutCall.participant_id.in_(chunk)).order_by(PayoutCall.id)
        ):
            assert stored.participant_id is not None
            calls.setdefault((stored.participant_id, stored.action), []).append(stored)
    items: list[_Item] = []
    for p, review in rows:
        platform, why_not = _route(p, platforms)
        for action in _actions(review):
            planned = Planned(
                participant_id=p.public_id,
                platform=platform,
                action=action,
                worker_id=p.worker_id,
                assignment_id=p.assignment_id,
                amount=amount_text(review.bonus_cents) if action == "bonus" else None,
                state="to_send",
                mode=p.mode,
            )
            history = calls.get((p.id, action), [])
            live = [c for c in history if c.status != "cancelled"]
            call = live[-1] if live else None
            token = f"{action}-{p.public_id}-{len(history) - len(live) + 1}"
            if call is not None:
                planned.call_id = call.id
                if call.status == "sent":
                    planned.state, planned.note = "sent", _sent_note(call)
                elif call.status == "pending" and call.stage == "paying":
                    planned.state = "unconfirmed"
                    planned.note = (
                        f"Prolific's answer to paying bulk bonus {call.external_id} never "
                        "came back; check it on Prolific (it is not paid again unless asked)"
                    )
                else:
                    planned.state = "retry"
                    planned.note = f"{call.status}: {call.error or 'no answer yet'}"
            elif why_not:
                planned.state, planned.note = "skipped", why_not
            elif missing := _credentials(platform, platforms):
                planned.note = missing
            request = (
                call.request
                if call is not None
                else _request(p, review, action, platforms, rule.reason)
            )
            if call is None and platform == "mturk" and action == "bonus":
                request = {**request, "UniqueRequestToken": token}
            items.append(_Item(planned, p, review, call, request, token))
    return items


def _sent_note(call: PayoutCall) -> str:
    when = call.sent_at.isoformat() if call.sent_at else "?"
    extra = f" (bulk {call.external_id})" if call.external_id else ""
    return f"sent {when}{extra}"


def plan(session: Session, platforms: Platforms) -> list[Planned]:
    """What a run would do, without sending or storing anything."""
    return [item.planned for item in _items(session, platforms)]


# -- sending ---------------------------------------------------------------------------------


def _record(session: Session, item: _Item, platforms: Platforms, now: datetime) -> PayoutCall:
    """The call stored and committed before it is sent (a new one, or the stored one's
    attempt counted); ``IntegrityError`` if another run recorded it first."""
    if item.call is None:
        call = PayoutCall(
            participant_id=item.participant.id,
            platform=item.planned.platform,
            action=item.planned.action,
            sandbox=item.participant.mode == "sandbox",
            request=item.request,
            unique_token=item.token,
            status="pending",
            stage="",
            attempts=1,
            created_at=now,
            attempted_at=now,
        )
        with write_transaction(session):
            session.add(call)
        return call
    call = item.call
    with write_transaction(session):
        claimed = session.execute(
            update(PayoutCall)
            .where(PayoutCall.id == call.id, PayoutCall.attempts == call.attempts)
            .values(attempts=call.attempts + 1, attempted_at=now, status="pending")
            .execution_options(synchronize_session=False)
        ).rowcount  # type: ignore[attr-defined]
    if not claimed:
        raise IntegrityError("claim", {}, Exception("another run is sending this call"))
    session.refresh(call)
    return call


def _mturk(call: PayoutCall, platforms: Platforms, retry: bool, now: datetime) -> Outcome:
    mturk = platforms.mturk
    assert mturk is not None
    if call.action in ("approve", "reject"):
        return mturk.decide(call.action, call.request)
    if call.action == "bonus":
        first = call.created_at
        if retry and now - first >= MTURK_TOKEN_LIFETIME and mturk.bonus_paid(call.request):
            return Outcome("sent", response={"already": "paid (ListBonusPayments)"})
        return mturk.send_bonus(call.request)
    raise ValueError(call.action)


def _prolific(session: Session, call: PayoutCall, platforms: Platforms, repay: bool) -> Outcome:
    prolific = platforms.prolific
    assert prolific is not None
    if call.action in ("approve", "reject"):
        return prolific.transition(call.request["submission_id"], call.request["body"])
    if call.stage == "":
        created = prolific.create_bonus(call.request["study_id"], call.request["csv_bonuses"])
        bulk_id = (created.response or {}).get("id")
        if created.status != "sent" or not bulk_id:
            # Nothing is paid by a set-up bulk: the next run sets up another one.
            return created if created.status != "sent" else Outcome("failed", created.response)
        with write_transaction(session):
            call.external_id, call.stage = str(bulk_id), "created"
            call.response = {"bulk": created.response}
    if call.stage == "paying" and not repay:
        return Outcome("unknown", error="pay request unconfirmed: not sent again")
    # The pay request is recorded as made before it is made: a crash now leaves "paying",
    # which is never paid again without the researcher's word.
    with write_transaction(session):
        call.stage = "paying"
    return prolific.pay_bonus(str(call.external_id))


def _apply(call: PayoutCall, outcome: Outcome, now: datetime) -> None:
    if outcome.status == "sent":
        call.status, call.sent_at = "sent", now
    elif outcome.status == "failed":
        call.status = "failed"
    else:
        call.status = "pending"
    if call.stage == "paying" and (outcome.status == "failed" or outcome.not_sent):
        call.stage = "created"  # refused, or never left: the same bulk may be paid later
    response = dict(call.response or {})
    if outcome.response is not None:
        response["answer"] = outcome.response
    call.response = response or None
    call.error = outcome.error


def send(
    session: Session,
    platforms: Platforms,
    *,
    repay_unconfirmed: bool = False,
    now: datetime | None = None,
) -> dict[str, Any]:
    """Send every call not yet sent (see the module's docstring); the plan with each
    call's outcome, and counts. :class:`PayoutsBusy` while another run is sending."""
    if not _RUN_LOCK.acquire(blocking=False):
        raise PayoutsBusy("a payout run is already under way; try again when it has finished")
    try:
        return _send(session, platforms, repay_unconfirmed, now)
    finally:
        _RUN_LOCK.release()


def _send(
    session: Session, platforms: Platforms, repay_unconfirmed: bool, now: datetime | None
) -> dict[str, Any]:
    items = _items(session, platforms)
    decided: dict[str, bool] = {}
    results: list[Planned] = []
    for item in items:
        planned = item.planned
        results.append(planned)
        state = planned.state
        if planned.action != "bonus":
            decided[planned.participant_id] = state == "sent"
        if state in ("sent", "skipped") or (state == "unconfirmed" and not repay_unconfirmed):
            continue
        if _credentials(planned.platform, platforms):
            planned.state = "skipped"
            continue
        if planned.action == "bonus" and not decided.get(planned.participant_id):
            planned.state, planned.note = "skipped", "waits for the approval to be sent"
            continue
        at = now or datetime.now(UTC)
        retry = item.call is not None
        try:
            call = _record(session, item, platforms, at)
        except IntegrityError:
            session.rollback()
            planned.state, planned.note = "skipped", "another run is sending this call"
            continue
        planned.call_id = call.id
        try:
            if call.platform == "mturk":
                outcome = _mturk(call, platforms, retry, at)
            else:
                outcome = _prolific(session, call, platforms, repay_unconfirmed)
        except Exception as exc:  # a bug or a surprise: the call stays pending, to retry
            log.exception("payout call %s failed unexpectedly", call.id)
            outcome = Outcome("unknown", error=f"{type(exc).__name__}: {exc}")
        with write_transaction(session):
            _apply(call, outcome, now or datetime.now(UTC))
        planned.state = {"sent": "sent", "failed": "failed"}.get(outcome.status, "pending")
        planned.note = outcome.error or ""
        if planned.action != "bonus":
            decided[planned.participant_id] = outcome.status == "sent"
        if outcome.status != "sent":
            log.warning(
                "payout %s %s of %s: %s",
                call.platform,
                call.action,
                planned.participant_id,
                outcome.error,
            )
    return summary(results)


def summary(entries: Iterable[Planned]) -> dict[str, Any]:
    rows = [e.to_dict() for e in entries]
    counts: dict[str, int] = {}
    for row in rows:
        counts[row["state"]] = counts.get(row["state"], 0) + 1
    return {"calls": rows, "counts": counts}


def status(session: Session) -> dict[str, Any]:
    """What the dashboard shows: calls by action and status, and the latest HIT expiries."""
    counts: dict[str, dict[str, int]] = {}
    for call in session.scalars(select(PayoutCall).where(PayoutCall.participant_id.is_not(None))):
        by_status = counts.setdefault(call.action, {})
        by_status[call.status] = by_status.get(call.status, 0) + 1
    expiries = session.scalars(
        select(PayoutCall)
        .where(PayoutCall.action == "expire_hit")
        .order_by(PayoutCall.id.desc())
        .limit(10)
    ).all()
    reviewed = session.scalars(select(Review.decision)).all()
    return {
        "reviewed": {d: reviewed.count(d) for d in ("approve", "reject")},
        "calls": counts,
        "hit_expiry": [
            {
                "hit_id": c.request.get("HITId"),
                "status": c.status,
                "sandbox": c.sandbox,
                "error": c.error,
                "at": (c.sent_at or c.attempted_at or c.created_at).isoformat(),
            }
            for c in expiries
        ],
    }
