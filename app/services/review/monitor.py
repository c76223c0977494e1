"""The live monitor (docs/protocol.md, section 7): who is taking the study right now, at
which step, for how long, and who has gone quiet. One query, whatever the number."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.models import Participant
from app.services.participant.flow import step_at

# No request for this long: the participant is marked stalled (still active until the
# abandonment time).
STALLED_AFTER_MINUTES = 10.0


def monitor(
    session: Session, abandon_after_minutes: float, now: datetime | None = None
) -> dict[str, Any]:
    """The active participants of every mode (stored status active and seen within the
    abandonment time), earliest arrival first."""
    now = now or datetime.now(UTC)
    rows = session.execute(
        select(
            Participant.public_id,
            Participant.condition,
            Participant.mode,
            Participant.robot_order,
            Participant.step_index,
            Participant.probe_steps,
            Participant.consent_at,
            Participant.step_started_at,
            Participant.last_seen_at,
        )
        .where(
            Participant.status == "active",
            Participant.last_seen_at >= now - timedelta(minutes=abandon_after_minutes),
        )
        .order_by(Participant.consent_at, Participant.id)
    ).all()
    stalled_after = timedelta(minutes=STALLED_AFTER_MINUTES)
    people = []
    for r in rows:
        started = r.step_started_at or r.consent_at
        people.append(
            {
                "participant_id": r.public_id,
                "condition": r.condition,
                "mode": r.mode,
                "step": step_at(r.robot_order or [], r.step_index, r.probe_steps).to_dict(),
                "seconds_on_step": max(0.0, (now - started).total_seconds()),
                "last_seen": r.last_seen_at.isoformat(),
                "stalled": now - r.last_seen_at > stalled_after,
            }
        )
    return {"now": now.isoformat(), "participants": people}
