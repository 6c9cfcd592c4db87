"""power analyses: the assumed PSE change per mass set

A power analysis of an adaptive protocol can assume an effect on the PSE
(``pse_shift``, as ``assistlab power --pse-shift``); existing analyses assumed none.

Revision ID: 0010_power_pse_shift
Revises: 0009_import_staging
Create Date: 2026-12-18 00:40:00
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0010_power_pse_shift"
down_revision = "0009_import_staging"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("power_runs") as batch:
        batch.add_column(sa.Column("pse_shift", sa.Float(), nullable=False, server_default="0"))


def downgrade() -> None:
    with op.batch_alter_table("power_runs") as batch:
        batch.drop_column("pse_shift")
