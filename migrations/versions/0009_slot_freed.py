"""slot freed: a run given up before completing holds no condition slot

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-20 23:30:00

``participant.slot_freed`` says why a run gave up its condition slot before completing:
RETURNED or TIMED-OUT (the participant's Prolific submission's status) or SCREENED-OUT
(the comprehension check failed as often as the study accepts). Such a run holds no slot
unless it completed.
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0009"
down_revision: str | None = "0008"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("participant") as batch:
        batch.add_column(sa.Column("slot_freed", sa.String(length=16), nullable=True))


def downgrade() -> None:
    # In place, as 0006 does: a batch that copies the table would have to drop the
    # participant table, which the answer tables' foreign keys refuse on SQLite.
    with op.batch_alter_table("participant", recreate="never") as batch:
        batch.drop_column("slot_freed")
