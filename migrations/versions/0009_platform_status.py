"""platform status: a returned or timed-out Prolific submission frees its slot

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-20 23:30:00

``participant.platform_status`` keeps what the recruiting platform says of a run the
participant gave up there (Prolific's RETURNED or TIMED-OUT); such a run holds no
condition slot unless it completed.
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
        batch.add_column(sa.Column("platform_status", sa.String(length=16), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("participant") as batch:
        batch.drop_column("platform_status")
