"""The researcher's review of a finished participant: approve (with a bonus) or reject (with a
reason), before anything is sent to a platform (app/services/review/payouts.py sends it).

The default bonus is the study config's rule: ``bonus.per_point`` (in ``bonus.currency``)
per point of game reward summed over the robots, never below 0 and at most ``bonus.max``,
in whole cents (half a cent rounds up). A decision can change until a call carrying it has
been sent (or may have been: a call whose answer never came back counts as sent).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from decimal import ROUND_HALF_UP, Decimal
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import write_transaction
from app.models import Event, Participant, PayoutCall, Review, Study
from app.services.review import quality
from app.services.review.dashboard import NotFound
from app.services.study.study_config import StudyConfig
from app.vocabulary import STUDY_ID

# No bonus above this, whatever the study config says (a typo must not pay a fortune).
MAX_BONUS = Decimal("100.00")
DEFAULT_BONUS_REASON = "Bonus for your team's score in the study's game. Thank you for taking part."
DECISIONS = ("approve", "reject")
# Calls that carry a decision (a HIT's expiry does not).
DECISION_ACTIONS = ("approve", "reject", "bonus")


class ReviewConflict(Exception):
    """The review cannot be made now (409): not finished, or already sent."""


class ReviewRefused(ValueError):
    """A value the review cannot take (422), naming the body field."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field
        self.message = message


@dataclass(frozen=True)
class BonusRule:
    per_point: Decimal
    currency: str
    max: Decimal
    reason: str
    # The base reward of an approved participant (the HIT's or the study's reward, which
    # the platform pays on approval): the study config's ``bonus.reward``, 0 if absent.
    # Only the bulk review's total shows it; nothing here sends it.
    reward: Decimal = Decimal(0)

    def cents(self, reward: float | None) -> int:
        """The rule's bonus for a total game reward, in cents."""
        if reward is None or reward <= 0:
            return 0
        amount = min(self.per_point * Decimal(str(reward)), self.max)
        return to_cents(amount)

    def to_dict(self) -> dict[str, Any]:
        return {
            "per_point": float(self.per_point),
            "currency": self.currency,
            "max": float(self.max),
            "reason": self.reason,
            "reward": float(self.reward),
        }


def to_cents(amount: Decimal) -> int:
    return int((amount * 100).quantize(Decimal(1), rounding=ROUND_HALF_UP))


def amount_text(cents: int) -> str:
    """Cents as MTurk's and Prolific's amount text: ``50`` -> ``"0.50"``."""
    return f"{cents // 100}.{cents % 100:02d}"


def bonus_rule(config: Mapping[str, Any] | None) -> BonusRule:
    """The rule of a study config (no ``bonus`` block: no bonus)."""
    block = StudyConfig(data=dict(config or {}), hash="").bonus
    per_point = Decimal(str(block.per_point))
    ceiling = MAX_BONUS if block.max is None else min(Decimal(str(block.max)), MAX_BONUS)
    return BonusRule(
        per_point=max(per_point, Decimal(0)),
        currency=block.currency,
        max=max(ceiling, Decimal(0)),
        reason=block.reason or DEFAULT_BONUS_REASON,
        reward=max(Decimal(str(block.reward)), Decimal(0)),
    )


def study_bonus_rule(session: Session) -> BonusRule:
    """The rule of the study config stored with the study."""
    study = session.get(Study, STUDY_ID)
    return bonus_rule(study.config if study is not None else None)


def _participant(session: Session, public_id: str, lock: bool = False) -> Participant:
    """The participant, or :class:`NotFound` (unknown, or deleted since the route looked).
    ``lock``: its row locked until the transaction ends, as a payout run locks it to claim
    a call (app/services/review/payouts.py), so a decision never changes under a claimed call."""
    query = select(Participant).where(Participant.public_id == public_id)
    participant = session.scalars(query.with_for_update() if lock else query).first()
    if participant is None:
        raise NotFound(public_id)
    return participant


def binding_call(session: Session, participant_id: int) -> PayoutCall | None:
    """The first call of the participant's decision that was sent, or may have been."""
    return session.scalars(
        select(PayoutCall)
        .where(
            PayoutCall.participant_id == participant_id,
            PayoutCall.action.in_(DECISION_ACTIONS),
            PayoutCall.status.in_(("sent", "pending")),
        )
        .order_by(PayoutCall.id)
    ).first()


def review_dict(review: Review | None, rule: BonusRule, call: PayoutCall | None) -> dict[str, Any]:
    if review is None:
        return {"decision": None, "rule": rule.to_dict(), "locked": False}
    return {
        "decision": review.decision,
        "reason": review.reason,
        "bonus": amount_text(review.bonus_cents),
        "bonus_cents": review.bonus_cents,
        "bonus_from_rule": bool(review.bonus_from_rule),
        "currency": rule.currency,
        "reviewed_at": review.reviewed_at.isoformat(),
        "reviewed_by": review.reviewed_by,
        "rule": rule.to_dict(),
        # Sent (or perhaps sent) to the platform: the decision can no longer change.
        "locked": call is not None,
        "sent": None
        if call is None
        else {"action": call.action, "status": call.status, "platform": call.platform},
    }


def review_of(session: Session, public_id: str) -> dict[str, Any]:
    participant = _participant(session, public_id)
    review = session.scalars(select(Review).where(Review.participant_id == participant.id)).first()
    rule = study_bonus_rule(session)
    result = review_dict(review, rule, binding_call(session, participant.id))
    if participant.status == "completed":
        reward = quality.assess(session, [participant])[participant.id].reward
        result["rule_bonus"] = amount_text(rule.cents(reward))
        result["reward"] = reward
    return result


def check_values(decision: str, reason: str | None, bonus: Decimal | None, rule: BonusRule) -> None:
    """Refuse a decision's values (:class:`ReviewRefused`) before anything is looked up."""
    if decision not in DECISIONS:
        raise ReviewRefused("decision", "must be approve or reject")
    if decision == "reject" and not (reason and reason.strip()):
        raise ReviewRefused("reason", "a rejection needs a reason (the worker is shown it)")
    if decision == "reject" and bonus is not None and bonus != 0:
        raise ReviewRefused("bonus", "a rejected participant is paid no bonus")
    if bonus is not None and (bonus < 0 or bonus > rule.max):
        raise ReviewRefused(
            "bonus", f"must be from 0 to {rule.max:.2f} (the study config's bonus.max)"
        )


@dataclass(frozen=True)
class _Outcome:
    """What a decision on one participant stores: the bonus in cents and whether the rule
    gave it; ``unchanged``: the stored review is this decision already."""

    review: Review | None
    cents: int
    from_rule: bool
    unchanged: bool


def _weigh(
    session: Session,
    participant: Participant,
    decision: str,
    reason: str | None,
    bonus: Decimal | None,
    rule: BonusRule,
    repeat_ok: bool,
    rewards: Mapping[int, float | None] | None = None,
) -> _Outcome:
    """The decision's bonus on ``participant``, or :class:`ReviewConflict` (not finished,
    or a different decision already sent). ``repeat_ok``: the very decision already sent
    is no conflict but ``unchanged`` (a bulk review sent again). ``rewards``: the game
    rewards by participant id, if already assessed (a batch's, at once)."""
    if participant.status != "completed":
        raise ReviewConflict(
            f"The participant has not finished the study (status {participant.status}); "
            "only finished participants are reviewed."
        )
    if decision == "reject":
        cents, from_rule = 0, bonus is None
    elif bonus is None:
        if rewards is None or participant.id not in rewards:
            rewards = {
                participant.id: quality.assess(session, [participant])[participant.id].reward
            }
        cents, from_rule = rule.cents(rewards[participant.id]), True
    else:
        cents, from_rule = to_cents(bonus), False
    review = session.scalars(select(Review).where(Review.participant_id == participant.id)).first()
    stripped = reason.strip() if reason else None
    same = (
        review is not None
        and (review.decision, review.reason, review.bonus_cents) == (decision, stripped, cents)
        and bool(review.bonus_from_rule) == from_rule
    )
    call = binding_call(session, participant.id)
    if call is not None and not (repeat_ok and same):
        when = call.sent_at or call.attempted_at or call.created_at
        raise ReviewConflict(
            f"The decision was already sent to {call.platform} ({call.action}, "
            f"{call.status}, {when.isoformat()}); it can no longer change."
        )
    return _Outcome(review, cents, from_rule, unchanged=same and repeat_ok)


def _record(
    session: Session,
    participant: Participant,
    decision: str,
    reason: str | None,
    outcome: _Outcome,
    by: str,
) -> Review:
    """Store the decision weighed by :func:`_weigh`, in the caller's write transaction."""
    review = outcome.review
    previous = None if review is None else review.decision
    if review is None:
        review = Review(participant_id=participant.id)
        session.add(review)
    review.decision = decision
    review.reason = reason.strip() if reason else None
    review.bonus_cents = outcome.cents
    review.bonus_from_rule = outcome.from_rule
    review.reviewed_by = by
    review.reviewed_at = datetime.now(UTC)
    # Calls of an earlier decision that the platform refused are dropped: the new
    # decision gets calls of its own.
    for failed in session.scalars(
        select(PayoutCall).where(
            PayoutCall.participant_id == participant.id,
            PayoutCall.action.in_(DECISION_ACTIONS),
            PayoutCall.status == "failed",
        )
    ):
        failed.status = "cancelled"
    session.add(
        Event(
            participant_id=participant.id,
            kind="reviewed",
            data={
                "decision": decision,
                "reason": review.reason,
                "bonus": amount_text(outcome.cents),
                "bonus_from_rule": outcome.from_rule,
                "by": by,
                "previous": previous,
            },
        )
    )
    session.flush()
    return review


def set_review(
    session: Session,
    public_id: str,
    decision: str,
    reason: str | None,
    bonus: Decimal | None,
    by: str = "admin",
) -> dict[str, Any]:
    """Record (or change) the decision on a finished participant. ``bonus`` ``None``: the
    study config's rule. Raises :class:`ReviewConflict` (not finished, already sent),
    :class:`ReviewRefused` (a value out of bounds) or :class:`NotFound`."""
    rule = study_bonus_rule(session)
    check_values(decision, reason, bonus, rule)
    with write_transaction(session):
        participant = _participant(session, public_id, lock=True)
        outcome = _weigh(session, participant, decision, reason, bonus, rule, repeat_ok=False)
        stored = _record(session, participant, decision, reason, outcome, by)
        result = review_dict(stored, rule, None)
    result["id"] = public_id
    return result


# -- many at once ----------------------------------------------------------------------------

# The most participants one bulk review takes (the participants list shows 200 a page).
MAX_BULK = 1000


class BulkRefused(Exception):
    """Some of a bulk review's participants cannot take the decision: none is stored.
    ``problems``: (position in the list, public id, why), in the list's order."""

    def __init__(self, problems: list[tuple[int, str, str]]) -> None:
        super().__init__("; ".join(f"{pid}: {why}" for _i, pid, why in problems))
        self.problems = problems


@dataclass(frozen=True)
class BulkItem:
    """One participant of a bulk review: its internal id (for the payouts of the batch)
    and what the review answers for it."""

    participant_id: int
    result: dict[str, Any]


def _duplicates(public_ids: list[str]) -> list[tuple[int, str, str]]:
    seen: set[str] = set()
    problems = []
    for index, public_id in enumerate(public_ids):
        if public_id in seen:
            problems.append((index, public_id, "listed more than once"))
        seen.add(public_id)
    return problems


def set_reviews(
    session: Session,
    public_ids: list[str],
    decision: str,
    reason: str | None,
    bonus: Decimal | None,
    by: str = "admin",
    *,
    dry_run: bool = False,
) -> list[BulkItem]:
    """The same decision on every participant listed, each by the rules of
    :func:`set_review`, all or none: one that cannot take it (unknown, not finished, a
    different decision already sent) raises :class:`BulkRefused` naming every such one,
    and nothing is stored. The very decision already sent to a participant is
    ``unchanged`` (a bulk review repeated changes nothing). ``dry_run``: checked and
    weighed the same way, nothing stored (what the confirmation shows)."""
    rule = study_bonus_rule(session)
    check_values(decision, reason, bonus, rule)
    if problems := _duplicates(public_ids):
        raise BulkRefused(problems)
    if dry_run:
        # Read only; a decision stored meanwhile is weighed again when the real one comes.
        return _bulk(session, public_ids, decision, reason, bonus, rule, by, store=False)
    with write_transaction(session):
        return _bulk(session, public_ids, decision, reason, bonus, rule, by, store=True)


def _bulk(
    session: Session,
    public_ids: list[str],
    decision: str,
    reason: str | None,
    bonus: Decimal | None,
    rule: BonusRule,
    by: str,
    *,
    store: bool,
) -> list[BulkItem]:
    found: dict[str, Participant] = {}
    for chunk in (public_ids[i : i + 500] for i in range(0, len(public_ids), 500)):
        query = select(Participant).where(Participant.public_id.in_(chunk))
        # Locked in id order (as a payout run locks each one to claim its call).
        for p in session.scalars(
            (query.with_for_update() if store else query).order_by(Participant.id)
        ):
            found[p.public_id] = p
    reward_cents = to_cents(rule.reward)
    rewards: dict[int, float | None] = {}
    if decision == "approve" and bonus is None:
        # The rule's bonus needs each one's game reward: assessed for the batch at once.
        finished = [p for p in found.values() if p.status == "completed"]
        rewards = {pid: q.reward for pid, q in quality.assess(session, finished).items()}
    problems: list[tuple[int, str, str]] = []
    items: list[BulkItem] = []
    for index, public_id in enumerate(public_ids):
        participant = found.get(public_id)
        if participant is None:
            problems.append((index, public_id, "unknown participant"))
            continue
        try:
            outcome = _weigh(
                session, participant, decision, reason, bonus, rule, repeat_ok=True, rewards=rewards
            )
        except ReviewConflict as exc:
            problems.append((index, public_id, str(exc)))
            continue
        if problems:
            continue  # nothing is stored: the others are only checked
        locked = binding_call(session, participant.id) is not None
        if store and not outcome.unchanged:
            _record(session, participant, decision, reason, outcome, by)
        # What the decision still pays (nothing once it was sent, or for a rejection).
        due = 0 if (locked or decision == "reject") else reward_cents + outcome.cents
        items.append(
            BulkItem(
                participant.id,
                {
                    "id": public_id,
                    "worker_id": participant.worker_id,
                    "source": participant.source,
                    "mode": participant.mode,
                    "state": "unchanged" if outcome.unchanged else "recorded",
                    "decision": decision,
                    "bonus": amount_text(outcome.cents),
                    "bonus_cents": outcome.cents,
                    "bonus_from_rule": outcome.from_rule,
                    "reward": amount_text(reward_cents if decision == "approve" else 0),
                    "due": amount_text(due),
                    "due_cents": due,
                    "locked": locked,
                },
            )
        )
    if problems:
        # Raised inside the write transaction: it rolls back, and nothing is stored.
        raise BulkRefused(problems)
    return items


def bulk_totals(items: list[BulkItem], rule: BonusRule) -> dict[str, Any]:
    """What a bulk review pays in all: rewards, bonuses, and their sum, of the decisions
    not yet sent."""
    rows = [i.result for i in items if i.result["due_cents"] > 0]
    reward = sum(to_cents(Decimal(r["reward"])) for r in rows)
    bonus = sum(r["bonus_cents"] for r in rows)
    return {
        "participants": len(items),
        "to_pay": len(rows),
        "reward": amount_text(reward),
        "bonus": amount_text(bonus),
        "total": amount_text(reward + bonus),
        "currency": rule.currency,
    }
