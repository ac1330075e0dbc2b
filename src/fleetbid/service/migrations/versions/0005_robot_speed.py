"""A robot's own speed (issue 20: the VDA 5050 factsheet's ``speedMax``; a robot agent's
``--speed``): NULL for robots of before, which drive at the fleet's speed

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-25 15:00:00.000000
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision: str = "0005"
down_revision: str | None = "0004"
branch_labels: str | None = None
depends_on: str | None = None


def upgrade() -> None:
    with op.batch_alter_table("amr") as batch:
        batch.add_column(sa.Column("speed", sa.Double(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("amr") as batch:
        batch.drop_column("speed")
