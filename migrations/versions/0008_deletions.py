"""deletions: a participant deleted at their request leaves an audit row

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-20 20:00:00

The participant's rows go; the audit row keeps when, a keyed hash of the worker ID (so
the same worker is still refused on arriving again), the run's mode, source, study and
condition, and how many rows were removed. Payout calls are records of money sent: they
stay, without the participant's link or identifiers, pointing at the audit row.
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0008"
down_revision: str | None = "0007"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "deletion",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("deleted_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("worker_hash", sa.String(length=64), nullable=False),
        sa.Column("mode", sa.String(length=16), nullable=False),
        sa.Column("source", sa.String(length=16), nullable=False),
        sa.Column("hit_id", sa.String(length=200), nullable=False),
        sa.Column("condition", sa.String(length=16), nullable=False),
        sa.Column("status", sa.String(length=16), nullable=False),
        sa.Column("requested_by", sa.String(length=16), nullable=False),
        sa.Column("deleted_by", sa.String(length=16), nullable=False),
        sa.Column("rows_removed", sa.Integer(), nullable=False),
        sa.Column("rows", sa.JSON(), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_deletion")),
    )
    op.create_index("ix_deletion_worker", "deletion", ["mode", "worker_hash"], unique=False)
    with op.batch_alter_table("payout_call") as batch:
        batch.add_column(sa.Column("deletion_id", sa.Integer(), nullable=True))
        batch.create_foreign_key(
            op.f("fk_payout_call_deletion_id_deletion"), "deletion", ["deletion_id"], ["id"]
        )


def downgrade() -> None:
    with op.batch_alter_table("payout_call") as batch:
        batch.drop_constraint(op.f("fk_payout_call_deletion_id_deletion"), type_="foreignkey")
        batch.drop_column("deletion_id")
    op.drop_index("ix_deletion_worker", table_name="deletion")
    op.drop_table("deletion")
