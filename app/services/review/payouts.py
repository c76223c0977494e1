"""Sending the researcher's decisions to the platforms: approve or reject each reviewed
participant's assignment (MTurk) or submission (Prolific), then pay the bonus.

Every call is stored in ``payout_call`` and committed *before* it is sent, then marked
``sent`` or ``failed`` with the platform's answer. Only the run holding a call's lease in
the database sends it (app/services/review/leases.py), so runs that overlap (two server
workers, the command beside the dashboard's button) send each call once: a call that
another run is sending is reported ``in_progress`` and left to it. Running again sends
nothing twice:

- a call already ``sent`` is skipped;
- a call left ``pending`` (no answer came back, or the process sending it died, and its
  lease has expired) is first checked with the platform where the platform can tell: an
  approval or rejection whose assignment or submission already has that status counts
  as sent and is not sent again. MTurk's bonus is sent again with the same
  ``UniqueRequestToken`` (MTurk refuses a used token, which means the first one was paid;
  after 24 hours, when MTurk forgets the token, the assignment's bonuses are listed
  first);
- a Prolific bonus keeps its bulk payment's id once it is set up, so a retry pays that
  one; Prolific pays a bulk again if asked again and cannot be asked whether it paid, so
  a pay request whose answer never came back is not sent again (``unconfirmed``) unless
  the researcher, having checked on Prolific, asks for it (``repay_unconfirmed``);
- a call the platform refused (``failed``) is sent again on the next run, same token;
- a participant whose row is gone (deleted), or whose review changed, after the run
  listed it is left out: the call is claimed in one transaction with the participant's
  row locked and the review checked, and a review cannot change once a call of it is
  claimed (app/services/review/review.py).

Who goes where: source ``mturk`` to MTurk, ``prolific`` to Prolific, ``direct`` nowhere.
Debug runs are never sent anywhere; sandbox runs only to MTurk's sandbox endpoint, when
``CALIB_MTURK_SANDBOX`` is on, and live runs only to the live endpoints (so with the
sandbox on, live MTurk participants wait).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Collection, Iterable
from contextlib import suppress
from dataclasses import asdict, dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.db import write_transaction
from app.models import Participant, PayoutCall, Review
from app.services.recruitment.platforms import Outcome, Platforms
from app.services.review import leases
from app.services.review.review import DECISION_ACTIONS, amount_text, study_bonus_rule

log = logging.getLogger("calib.payouts")

# MTurk remembers a UniqueRequestToken for 24 hours.
MTURK_TOKEN_LIFETIME = timedelta(hours=24)
MAX_FEEDBACK = 1024  # MTurk's RequesterFeedback


@dataclass
class Planned:
    """One call the run would make (or a participant it leaves out, with why)."""

    participant_id: str
    platform: str
    action: str
    worker_id: str
    assignment_id: str
    amount: str | None
    # to_send | retry | sent | unconfirmed | in_progress | skipped, and once sent
    # failed | pending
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
    """A call as the run listed it, in plain values (a rolled-back transaction expires the
    session's objects, and a participant's row may be gone by the time it is sent)."""

    planned: Planned
    participant_id: int
    # The review as listed: (decision, bonus_cents, reason).
    reviewed: tuple[str, int, str | None]
    call: PayoutCall | None
    request: dict[str, Any]
    token: str


def _items(
    session: Session, platforms: Platforms, now: datetime, only: Collection[int] | None = None
) -> list[_Item]:
    rule = study_bonus_rule(session)
    query = select(Participant, Review).join(Review, Review.participant_id == Participant.id)
    if only is not None:
        query = query.where(Participant.id.in_(list(only)))
    rows = session.execute(query.order_by(Participant.id)).all()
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
                planned.state, planned.note = _stored_state(call, now)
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
            reviewed = (review.decision, review.bonus_cents, review.reason)
            items.append(_Item(planned, p.id, reviewed, call, request, token))
    return items


def _stored_state(call: PayoutCall, now: datetime) -> tuple[str, str]:
    """(state, note) of a stored call."""
    if call.status == "sent":
        return "sent", _sent_note(call)
    if call.status == "cancelled":
        return "skipped", "cancelled: the review changed"
    if leases.held(call, now):
        until = call.lease_expires_at.isoformat() if call.lease_expires_at else "?"
        return "in_progress", f"being sent by another run ({call.lease_owner}, lease until {until})"
    if call.status == "pending" and call.stage == "paying":
        return "unconfirmed", (
            f"Prolific's answer to paying bulk bonus {call.external_id} never came back; "
            "check it on Prolific (it is not paid again unless asked)"
        )
    if call.lease_owner is not None:
        return "retry", (
            f"{call.status}: the run sending it ({call.lease_owner}) stopped before the "
            "answer came; checked with the platform before it is sent again"
        )
    return "retry", f"{call.status}: {call.error or 'no answer yet'}"


def _sent_note(call: PayoutCall) -> str:
    when = call.sent_at.isoformat() if call.sent_at else "?"
    extra = f" (bulk {call.external_id})" if call.external_id else ""
    return f"sent {when}{extra}"


def plan(
    session: Session,
    platforms: Platforms,
    now: datetime | None = None,
    only: Collection[int] | None = None,
) -> list[Planned]:
    """What a run would do, without sending or storing anything (``only``: for these
    participants, by internal id)."""
    return [item.planned for item in _items(session, platforms, now or datetime.now(UTC), only)]


# -- sending ---------------------------------------------------------------------------------


def _as_listed(session: Session, item: _Item) -> str:
    """Why the call can no longer go as the run listed it ("" if it can). Locks the
    participant's row until the transaction ends (on PostgreSQL; SQLite's writers take
    turns anyway), so a review that changes or a deletion waits for the claim, or the
    claim for them."""
    locked = session.scalar(
        select(Participant.id).where(Participant.id == item.participant_id).with_for_update()
    )
    if locked is None:
        return "the participant's record is gone (deleted): nothing is sent"
    reviewed = session.execute(
        select(Review.decision, Review.bonus_cents, Review.reason).where(
            Review.participant_id == item.participant_id
        )
    ).first()
    if reviewed is None or tuple(reviewed) != item.reviewed:
        return "the review changed after this run read it: run again to send the new decision"
    return ""


@dataclass
class _Claim:
    call: PayoutCall
    # The call was pending before (it may have been made): check with the platform first.
    recheck: bool


def _claim(session: Session, item: _Item, owner: str, now: datetime) -> _Claim | None:
    """The call stored (a new one) or taken (a stored one) with this run's lease, and
    committed, before it is sent; ``None`` when this run must not send it, with the item's
    state saying why (another run has it or sent it, the participant is gone, the review
    changed)."""
    planned = item.planned
    try:
        with write_transaction(session):
            why_not = _as_listed(session, item)
            if why_not:
                planned.state, planned.note = "skipped", why_not
                return None
            if item.call is None:
                call = PayoutCall(
                    participant_id=item.participant_id,
                    platform=planned.platform,
                    action=planned.action,
                    sandbox=planned.mode == "sandbox",
                    request=item.request,
                    unique_token=item.token,
                    status="pending",
                    stage="",
                    attempts=1,
                    created_at=now,
                    attempted_at=now,
                    **leases.terms(owner, now),
                )
                session.add(call)
                session.flush()
                return _Claim(call, recheck=False)
            call = item.call
            # Read again under the participant's lock: every claim takes that lock first,
            # so no other run takes the call between this read and the update. The run
            # holding it may store its answer meanwhile, but a held call reads pending,
            # and so is checked with the platform first.
            session.refresh(call)
            recheck = call.status == "pending"
            if leases.take(session, call, owner, now):
                return _Claim(call, recheck)
            planned.state, planned.note = _stored_state(call, now)
            return None
    except IntegrityError:
        # Another run stored the same call (its unique token) first.
        stored = session.scalars(
            select(PayoutCall).where(PayoutCall.unique_token == item.token)
        ).first()
        session.commit()
        if stored is None:
            planned.state, planned.note = "skipped", "another run is storing this call"
        else:
            planned.call_id = stored.id
            planned.state, planned.note = _stored_state(stored, now)
        return None


def _mturk(call: PayoutCall, platforms: Platforms, recheck: bool, now: datetime) -> Outcome:
    mturk = platforms.mturk
    assert mturk is not None
    if call.action in ("approve", "reject"):
        return mturk.decide(call.action, call.request, recheck=recheck)
    if call.action == "bonus":
        first = call.created_at
        if (
            call.attempts > 1
            and now - first >= MTURK_TOKEN_LIFETIME
            and mturk.bonus_paid(call.request)
        ):
            return Outcome("sent", response={"already": "paid (ListBonusPayments)"})
        return mturk.send_bonus(call.request)
    raise ValueError(call.action)


LOST_LEASE = "another run took this call over (its lease had expired)"


def _prolific(
    session: Session,
    call: PayoutCall,
    platforms: Platforms,
    owner: str,
    recheck: bool,
    repay: bool,
    clock: Callable[[], datetime],
) -> Outcome:
    prolific = platforms.prolific
    assert prolific is not None
    if call.action in ("approve", "reject"):
        return prolific.transition(
            call.request["submission_id"], call.request["body"], recheck=recheck
        )
    if call.stage == "":
        created = prolific.create_bonus(call.request["study_id"], call.request["csv_bonuses"])
        bulk_id = (created.response or {}).get("id")
        if created.status != "sent" or not bulk_id:
            # Nothing is paid by a set-up bulk: the next run sets up another one.
            return created if created.status != "sent" else Outcome("failed", created.response)
        with write_transaction(session):
            kept = leases.renew(
                session,
                call,
                owner,
                clock(),
                external_id=str(bulk_id),
                stage="created",
                response={"bulk": created.response},
            )
        if not kept:
            return Outcome("unknown", error=f"{LOST_LEASE}: bulk {bulk_id} set up, not paid")
    if call.stage == "paying" and not repay:
        return Outcome("unknown", error="pay request unconfirmed: not sent again")
    # The pay request is recorded as made before it is made: a crash now leaves "paying",
    # which is never paid again without the researcher's word.
    with write_transaction(session):
        kept = leases.renew(session, call, owner, clock(), stage="paying")
    if not kept:
        return Outcome("unknown", error=f"{LOST_LEASE}: not paid")
    return prolific.pay_bonus(str(call.external_id))


def _answer(call: PayoutCall, outcome: Outcome, now: datetime) -> dict[str, Any]:
    """The columns that store the platform's answer to the call."""
    values: dict[str, Any] = {"error": outcome.error}
    if outcome.status == "sent":
        values.update(status="sent", sent_at=now)
    else:
        values["status"] = "failed" if outcome.status == "failed" else "pending"
    if call.stage == "paying" and (outcome.status == "failed" or outcome.not_sent):
        values["stage"] = "created"  # refused, or never left: the same bulk may be paid later
    response = dict(call.response or {})
    if outcome.response is not None:
        response["answer"] = outcome.response
    values["response"] = response or None
    return values


def send(
    session: Session,
    platforms: Platforms,
    *,
    repay_unconfirmed: bool = False,
    now: datetime | None = None,
    only: Collection[int] | None = None,
) -> dict[str, Any]:
    """Send every call not yet sent that no other run is sending (see the module's
    docstring); the plan with each call's outcome, and counts. ``only``: the calls of
    these participants (by internal id), as a bulk review sends its batch's."""

    def clock() -> datetime:
        return now or datetime.now(UTC)

    owner = leases.new_owner()
    items = _items(session, platforms, clock(), only)
    decided: dict[str, bool] = {}
    results: list[Planned] = []
    for item in items:
        planned = item.planned
        results.append(planned)
        state = planned.state
        if planned.action != "bonus":
            decided[planned.participant_id] = state == "sent"
        if state in ("sent", "skipped", "in_progress") or (
            state == "unconfirmed" and not repay_unconfirmed
        ):
            continue
        if _credentials(planned.platform, platforms):
            planned.state = "skipped"
            continue
        if planned.action == "bonus" and not decided.get(planned.participant_id):
            planned.state, planned.note = "skipped", "waits for the approval to be sent"
            continue
        at = clock()
        claim = _claim(session, item, owner, at)
        if claim is None:
            if planned.action != "bonus":
                decided[planned.participant_id] = planned.state == "sent"
            continue
        call = claim.call
        planned.call_id = call.id
        try:
            if call.platform == "mturk":
                outcome = _mturk(call, platforms, claim.recheck, at)
            else:
                outcome = _prolific(
                    session, call, platforms, owner, claim.recheck, repay_unconfirmed, clock
                )
        except Exception as exc:  # a bug or a surprise: the call stays pending, to retry
            log.exception("payout call %s failed unexpectedly", call.id)
            outcome = Outcome("unknown", error=f"{type(exc).__name__}: {exc}")
        except BaseException:
            # The run is stopped mid-call (the process is going down): whether the call
            # was made is not known. It stays pending, its lease given back so that the
            # next run checks it at once rather than after the lease's expiry.
            with suppress(Exception), write_transaction(session):
                leases.release(session, call, owner)
            raise
        with write_transaction(session):
            kept = leases.release(session, call, owner, **_answer(call, outcome, clock()))
        if not kept:
            log.error("payout call %s: %s before its answer was stored", call.id, LOST_LEASE)
            planned.state, planned.note = (
                "pending",
                f"{LOST_LEASE}; this run's answer: " + (outcome.error or outcome.status),
            )
        else:
            planned.state = {"sent": "sent", "failed": "failed"}.get(outcome.status, "pending")
            planned.note = outcome.error or ""
        if planned.action != "bonus":
            decided[planned.participant_id] = kept and outcome.status == "sent"
        if outcome.status != "sent":
            log.warning(
                "payout %s %s of %s: %s",
                call.platform,
                call.action,
                planned.participant_id,
                outcome.error,
            )
    return summary(results)


def batch_calls(
    session: Session, platforms: Platforms, participant_ids: Collection[int], *, send_now: bool
) -> dict[str, list[dict[str, Any]]]:
    """The calls of a batch of reviewed participants (a bulk review's) by public id: sent
    now (``send_now``, by :func:`send`), or as a run would send them."""
    if send_now:
        calls = send(session, platforms, only=participant_ids)["calls"]
    else:
        calls = summary(plan(session, platforms, only=participant_ids))["calls"]
    by_id: dict[str, list[dict[str, Any]]] = {}
    for call in calls:
        by_id.setdefault(call["participant_id"], []).append(call)
    return by_id


def summary(entries: Iterable[Planned]) -> dict[str, Any]:
    rows = [e.to_dict() for e in entries]
    counts: dict[str, int] = {}
    for row in rows:
        counts[row["state"]] = counts.get(row["state"], 0) + 1
    return {"calls": rows, "counts": counts}


def status(session: Session) -> dict[str, Any]:
    """What the dashboard shows: calls by action and status, and the latest HIT expiries."""
    counts: dict[str, dict[str, int]] = {}
    # A deleted participant's calls stay counted: they are the record of money sent.
    decisions = select(PayoutCall).where(PayoutCall.action.in_(DECISION_ACTIONS))
    for call in session.scalars(decisions):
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
