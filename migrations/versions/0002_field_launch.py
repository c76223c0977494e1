"""field launch: case-insensitive worker IDs, step and first-answer times, admin sessions

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-16 06:00:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0002"
down_revision: str | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("participant", schema=None) as batch_op:
        batch_op.add_column(sa.Column("worker_key", sa.String(length=200), nullable=True))
        batch_op.add_column(sa.Column("step_started_at", sa.DateTime(timezone=True), nullable=True))
        batch_op.add_column(sa.Column("first_answer_at", sa.DateTime(timezone=True), nullable=True))
    participant = sa.table(
        "participant",
        sa.column("worker_id", sa.String),
        sa.column("worker_key", sa.String),
        sa.column("step_index", sa.Integer),
        sa.column("consent_at", sa.DateTime(timezone=True)),
        sa.column("last_seen_at", sa.DateTime(timezone=True)),
        sa.column("step_started_at", sa.DateTime(timezone=True)),
        sa.column("first_answer_at", sa.DateTime(timezone=True)),
    )
    # Existing rows: the key is the lower-cased ID (every stored ID is ASCII in practice;
    # lower() and casefold() agree there); a participant past the instructions has
    # answered; the current step is taken to have begun at the last request.
    op.execute(participant.update().values(worker_key=sa.func.lower(participant.c.worker_id)))
    op.execute(
        participant.update()
        .where(participant.c.step_index > 0)
        .values(first_answer_at=participant.c.last_seen_at)
    )
    op.execute(participant.update().values(step_started_at=participant.c.last_seen_at))
    with op.batch_alter_table("participant", schema=None) as batch_op:
        batch_op.alter_column("worker_key", existing_type=sa.String(length=200), nullable=False)
        batch_op.create_unique_constraint(
            batch_op.f("uq_participant_mode_worker_key"), ["mode", "worker_key"]
        )

    op.create_table(
        "admin_session",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("sid", sa.String(length=64), nullable=False),
        sa.Column("client", sa.String(length=64), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("expires_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("ended_at", sa.DateTime(timezone=True), nullable=True),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_admin_session")),
        sa.UniqueConstraint("sid", name=op.f("uq_admin_session_sid")),
    )


def downgrade() -> None:
    op.drop_table("admin_session")
    with op.batch_alter_table("participant", schema=None) as batch_op:
        batch_op.drop_constraint(batch_op.f("uq_participant_mode_worker_key"), type_="unique")
        batch_op.drop_column("first_answer_at")
        batch_op.drop_column("step_started_at")
        batch_op.drop_column("worker_key")
