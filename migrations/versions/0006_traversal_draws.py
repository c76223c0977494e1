"""traversal draws: the pool draw each traversal participant is given per robot

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-20 17:00:00

A traversal participant sees one draw of each robot's pool (docs/protocol.md, section
10), stored as ``{robot: draw index}``; every other participant has none. Participants
stored before this revision saw a schema-1 bundle, whose pool is its one draw: theirs is
draw 0 of every robot they met.
"""

import json
from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0006"
down_revision: str | None = "0005"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

participant = sa.table(
    "participant",
    sa.column("id", sa.Integer()),
    sa.column("condition", sa.String()),
    sa.column("robot_order", sa.JSON()),
    sa.column("draws", sa.JSON()),
)


def upgrade() -> None:
    with op.batch_alter_table("participant") as batch:
        batch.add_column(sa.Column("draws", sa.JSON(), nullable=True))
    connection = op.get_bind()
    rows = connection.execute(
        sa.select(participant.c.id, participant.c.robot_order).where(
            participant.c.condition == "traversal"
        )
    ).all()
    for participant_id, robot_order in rows:
        robots = json.loads(robot_order) if isinstance(robot_order, str) else robot_order
        connection.execute(
            participant.update()
            .where(participant.c.id == participant_id)
            .values(draws=dict.fromkeys(robots or [], 0))
        )


def downgrade() -> None:
    # In place (SQLite 3.35 and later drop a plain column themselves): a batch that copies
    # the table would have to drop the participant table, which the answer tables' foreign
    # keys refuse as soon as it holds participants.
    with op.batch_alter_table("participant", recreate="never") as batch:
        batch.drop_column("draws")
