"""mturk hits: the HITs this server created, and the qualification that keeps earlier
studies' workers out

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-20 20:00:00

``python -m app hits create`` and the dashboard's HITs page store each HIT before CreateHIT
is sent (with its UniqueRequestToken), so that they can list, extend and expire it, and
the qualification of ``--exclude-previous`` is created once per endpoint (live, sandbox).
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0007"
down_revision: str | None = "0006"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "mturk_hit",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("hit_id", sa.String(length=64), nullable=True),
        sa.Column("hit_type_id", sa.String(length=64), nullable=True),
        sa.Column("sandbox", sa.Boolean(), nullable=False),
        sa.Column("status", sa.String(length=16), nullable=False),
        sa.Column("title", sa.String(length=200), nullable=False),
        sa.Column("url", sa.String(length=2000), nullable=False),
        sa.Column("reward", sa.String(length=16), nullable=False),
        sa.Column("max_assignments", sa.Integer(), nullable=False),
        sa.Column("exclude_previous", sa.Boolean(), nullable=False),
        sa.Column("excluded_workers", sa.Integer(), nullable=False),
        sa.Column("request", sa.JSON(), nullable=False),
        sa.Column("unique_token", sa.String(length=64), nullable=False),
        sa.Column("error", sa.Text(), nullable=True),
        sa.Column("expires_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_mturk_hit")),
        sa.UniqueConstraint("hit_id", name=op.f("uq_mturk_hit_hit_id")),
        sa.UniqueConstraint("unique_token", name=op.f("uq_mturk_hit_unique_token")),
    )
    op.create_table(
        "mturk_qualification",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("sandbox", sa.Boolean(), nullable=False),
        sa.Column("qualification_type_id", sa.String(length=64), nullable=False),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_mturk_qualification")),
        sa.UniqueConstraint("sandbox", name=op.f("uq_mturk_qualification_sandbox")),
        sa.UniqueConstraint(
            "qualification_type_id", name=op.f("uq_mturk_qualification_qualification_type_id")
        ),
    )


def downgrade() -> None:
    op.drop_table("mturk_qualification")
    op.drop_table("mturk_hit")
