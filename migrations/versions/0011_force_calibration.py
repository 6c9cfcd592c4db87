"""force calibrations: the rig's force gain against a reference weight, per session

The stimulus-fidelity check reads each trial's force gain from its session's force
calibration (a mis-scaled force sensor cannot be seen in a trial's own signals).
Existing sessions have none: their trials say the calibration is missing.

Revision ID: 0011_force_calibration
Revises: 0010_power_pse_shift
Create Date: 2026-12-18 03:00:00
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

import app.db

revision = "0011_force_calibration"
down_revision = "0010_power_pse_shift"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "force_calibrations",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("session_id", sa.Integer(), nullable=False),
        sa.Column("reference_mass_kg", sa.Float(), nullable=False),
        sa.Column("gain", sa.Float(), nullable=False),
        sa.Column("loaded_n", sa.Float(), nullable=False),
        sa.Column("tare_n", sa.Float(), nullable=False),
        sa.Column("noise_n", sa.Float(), nullable=False),
        sa.Column("loaded_samples", sa.Integer(), nullable=False),
        sa.Column("tare_samples", sa.Integer(), nullable=False),
        sa.Column("rig_mode", sa.String(length=20), nullable=False),
        sa.Column("created_by", sa.String(length=120), nullable=False),
        sa.Column("created_at", app.db.UTCDateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(["session_id"], ["sessions.id"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id"),
    )
    op.create_index("ix_force_calibrations_session_id", "force_calibrations", ["session_id"])


def downgrade() -> None:
    op.drop_index("ix_force_calibrations_session_id", table_name="force_calibrations")
    op.drop_table("force_calibrations")
