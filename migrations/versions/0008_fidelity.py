"""trials' stimulus-fidelity figures

Each run's check of what the rig rendered (apparent inertia and friction, latency,
tracking error, late samples, flagged and why) is stored with its trial. Existing
trials get none; ``assistlab fidelity EXPERIMENT`` computes theirs from the stored signals.

Revision ID: 0008_fidelity
Revises: 0007_allocation
Create Date: 2026-12-17 23:15:00
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op
from sqlalchemy import Text
from sqlalchemy.dialects import postgresql

revision = "0008_fidelity"
down_revision = "0007_allocation"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("trials") as batch:
        batch.add_column(
            sa.Column(
                "fidelity", sa.JSON().with_variant(postgresql.JSONB(astext_type=Text()), "postgresql"), nullable=True
            )
        )


def downgrade() -> None:
    with op.batch_alter_table("trials") as batch:
        batch.drop_column("fidelity")
