"""adaptive condition: probe steps per participant, the probes' answers, planned demos

Revision ID: 0004
Revises: 0003
Create Date: 2027-01-10 09:00:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004"
down_revision: str | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("participant") as batch:
        batch.add_column(sa.Column("probe_steps", sa.Integer(), server_default="0", nullable=False))
    op.create_table(
        "probe",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("participant_id", sa.Integer(), nullable=False),
        sa.Column("robot", sa.String(length=8), nullable=False),
        sa.Column("probe", sa.Integer(), nullable=False),
        sa.Column("query_index", sa.Integer(), nullable=False),
        sa.Column("selected", sa.Boolean(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["participant_id"], ["participant.id"], name=op.f("fk_probe_participant_id_participant")
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_probe")),
        sa.UniqueConstraint(
            "participant_id",
            "robot",
            "probe",
            "query_index",
            name=op.f("uq_probe_participant_id_robot_probe_query_index"),
        ),
    )
    op.create_index(op.f("ix_probe_participant_id"), "probe", ["participant_id"], unique=False)
    op.create_table(
        "planned_demo",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("participant_id", sa.Integer(), nullable=False),
        sa.Column("robot", sa.String(length=8), nullable=False),
        sa.Column("demo_index", sa.Integer(), nullable=False),
        sa.Column("status", sa.String(length=16), nullable=False),
        sa.Column("fallback", sa.Boolean(), nullable=False),
        sa.Column("reason", sa.Text(), nullable=True),
        sa.Column("belief", sa.JSON(), nullable=True),
        sa.Column("plan", sa.JSON(), nullable=True),
        sa.Column("solver_status", sa.String(length=64), nullable=True),
        sa.Column("seconds", sa.Float(), nullable=True),
        sa.Column("solver_seconds", sa.Float(), nullable=True),
        sa.Column("config_hash", sa.String(length=64), nullable=False),
        sa.Column("checks", sa.JSON(), nullable=True),
        sa.Column("demo", sa.JSON(), nullable=True),
        sa.Column("attempts", sa.Integer(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("planned_at", sa.DateTime(timezone=True), nullable=True),
        sa.ForeignKeyConstraint(
            ["participant_id"],
            ["participant.id"],
            name=op.f("fk_planned_demo_participant_id_participant"),
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_planned_demo")),
        sa.UniqueConstraint(
            "participant_id",
            "robot",
            "demo_index",
            name=op.f("uq_planned_demo_participant_id_robot_demo_index"),
        ),
    )
    op.create_index(
        op.f("ix_planned_demo_participant_id"), "planned_demo", ["participant_id"], unique=False
    )


def downgrade() -> None:
    op.drop_index(op.f("ix_planned_demo_participant_id"), table_name="planned_demo")
    op.drop_table("planned_demo")
    op.drop_index(op.f("ix_probe_participant_id"), table_name="probe")
    op.drop_table("probe")
    with op.batch_alter_table("participant") as batch:
        batch.drop_column("probe_steps")
