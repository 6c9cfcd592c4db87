"""trials' adaptive stimulus

An adaptive protocol's trial stores what it presents (the level, track, interval and
reference of its condition's procedure) when it starts running. Existing trials get
none: their protocols have no adaptive instrument.

Revision ID: 0005_stimulus
Revises: 0004_audit
Create Date: 2026-12-17 20:10:00
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op
from sqlalchemy import Text
from sqlalchemy.dialects import postgresql

revision = "0005_stimulus"
down_revision = "0004_audit"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("trials") as batch:
        batch.add_column(
            sa.Column(
                "stimulus", sa.JSON().with_variant(postgresql.JSONB(astext_type=Text()), "postgresql"), nullable=True
            )
        )


def downgrade() -> None:
    with op.batch_alter_table("trials") as batch:
        batch.drop_column("stimulus")
