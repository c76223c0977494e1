"""The researcher's review of a finished participant: approve (with a bonus) or reject (with a
reason), before anything is sent to a platform (app/services/payouts.py sends it).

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
from app.services import quality
from app.services.dashboard import NotFound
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
        }


def to_cents(amount: Decimal) -> int:
    return int((amount * 100).quantize(Decimal(1), rounding=ROUND_HALF_UP))


def amount_text(cents: int) -> str:
    """Cents as MTurk's and Prolific's amount text: ``50`` -> ``"0.50"``."""
    return f"{cents // 100}.{cents % 100:02d}"


def bonus_rule(config: Mapping[str, Any] | None) -> BonusRule:
    """The rule of a study config (no ``bonus`` block: no bonus)."""
    block = (config or {}).get("bonus") or {}
    per_point = Decimal(str(block.get("per_point", 0)))
    top = block.get("max")
    ceiling = MAX_BONUS if top is None else min(Decimal(str(top)), MAX_BONUS)
    return BonusRule(
        per_point=max(per_point, Decimal(0)),
        currency=str(block.get("currency", "USD")),
        max=max(ceiling, Decimal(0)),
        reason=str(block.get("reason") or DEFAULT_BONUS_REASON),
    )


def study_bonus_rule(session: Session) -> BonusRule:
    """The rule of the study config stored with the study."""
    study = session.get(Study, STUDY_ID)
    return bonus_rule(study.config if study is not None else None)


def _participant(session: Session, public_id: str, lock: bool = False) -> Participant:
    """The participant, or :class:`NotFound` (unknown, or deleted since the route looked).
    ``lock``: its row locked until the transaction ends, as a payout run locks it to claim
    a call (app/services/payouts.py), so a decision never changes under a claimed call."""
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
    if decision not in DECISIONS:
        raise ReviewRefused("decision", "must be approve or reject")
    if decision == "reject" and not (reason and reason.strip()):
        raise ReviewRefused("reason", "a rejection needs a reason (the worker is shown it)")
    if decision == "reject" and bonus is not None and bonus != 0:
        raise ReviewRefused("bonus", "a rejected participant is paid no bonus")
    rule = study_bonus_rule(session)
    if bonus is not None and (bonus < 0 or bonus > rule.max):
        raise ReviewRefused(
            "bonus", f"must be from 0 to {rule.max:.2f} (the study config's bonus.max)"
        )
    with write_transaction(session):
        participant = _participant(session, public_id, lock=True)
        if participant.status != "completed":
            raise ReviewConflict(
                f"The participant has not finished the study (status {participant.status}); "
                "only finished participants are reviewed."
            )
        call = binding_call(session, participant.id)
        if call is not None:
            when = call.sent_at or call.attempted_at or call.created_at
            raise ReviewConflict(
                f"The decision was already sent to {call.platform} ({call.action}, "
                f"{call.status}, {when.isoformat()}); it can no longer change."
            )
        if decision == "reject":
            cents, from_rule = 0, bonus is None
        elif bonus is None:
            reward = quality.assess(session, [participant])[participant.id].reward
            cents, from_rule = rule.cents(reward), True
        else:
            cents, from_rule = to_cents(bonus), False
        review = session.scalars(
            select(Review).where(Review.participant_id == participant.id)
        ).first()
        previous = None if review is None else review.decision
        if review is None:
            review = Review(participant_id=participant.id)
            session.add(review)
        review.decision = decision
        review.reason = reason.strip() if reason else None
        review.bonus_cents = cents
        review.bonus_from_rule = from_rule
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
                    "bonus": amount_text(cents),
                    "bonus_from_rule": from_rule,
                    "by": by,
                    "previous": previous,
                },
            )
        )
        session.flush()
        result = review_dict(review, rule, None)
    result["id"] = public_id
    return result
