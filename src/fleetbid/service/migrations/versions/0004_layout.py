"""Floor layouts (issue 6, SPEC §10): the stored layout and its versions, tasks' nodes, robots'
place on the layout

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-17 18:00:00.000000
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import mysql

revision: str = "0004"
down_revision: str | None = "0003"
branch_labels: str | None = None
depends_on: str | None = None

# A layout's JSON runs to hundreds of kilobytes: MariaDB's TEXT holds 64 KiB, LONGTEXT 4 GiB.
LONG_TEXT = sa.Text().with_variant(mysql.LONGTEXT(), "mysql", "mariadb")


def upgrade() -> None:
    # Every layout the service was started on, one row a version; the newest is the current one.
    op.create_table(
        "layout",
        sa.Column("version", sa.Integer(), autoincrement=False, nullable=False),
        sa.Column("map_id", sa.String(length=128), nullable=False),
        sa.Column("source", sa.String(length=255), nullable=False),
        sa.Column("data", LONG_TEXT, nullable=False),
        sa.Column("loaded_at", sa.Double(), nullable=False),
        sa.PrimaryKeyConstraint("version"),
    )
    with op.batch_alter_table("task") as batch:
        batch.add_column(sa.Column("start_node", sa.String(length=128), nullable=True))
        batch.add_column(sa.Column("end_node", sa.String(length=128), nullable=True))
    with op.batch_alter_table("amr") as batch:
        batch.add_column(sa.Column("node", sa.String(length=128), nullable=True))
        batch.add_column(sa.Column("next_node", sa.String(length=128), nullable=True))
        batch.add_column(sa.Column("progress", sa.Double(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("amr") as batch:
        batch.drop_column("progress")
        batch.drop_column("next_node")
        batch.drop_column("node")
    with op.batch_alter_table("task") as batch:
        batch.drop_column("end_node")
        batch.drop_column("start_node")
    op.drop_table("layout")
