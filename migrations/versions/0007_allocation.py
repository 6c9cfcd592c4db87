"""counterbalancing rows on sessions, pilot sessions, consent waivers, tap times, case-blind subject codes

Existing person sessions keep the Latin / Williams row their schedule was built with
(``allocation_row`` from the stored schedule; the schedule and its hash do not change);
virtual sessions hold none. Existing answers get their upload time as their tap time.
An attempt re-run while it awaited responses is marked ``superseded`` in its state.
Subject codes that differ only in case (``s01`` and ``S01``) stop the upgrade with
their list: rename one of each pair, then upgrade again.

Revision ID: 0007_allocation
Revises: 0006_power
Create Date: 2026-12-17 20:20:00
"""

from __future__ import annotations

import json

import sqlalchemy as sa
from alembic import op

import app.db

revision = "0007_allocation"
down_revision = "0006_power"
branch_labels = None
depends_on = None


def _refuse_case_duplicates(conn) -> None:
    rows = conn.execute(
        sa.text(
            "SELECT lower(code), code FROM subjects WHERE lower(code) IN "
            "(SELECT lower(code) FROM subjects GROUP BY lower(code) HAVING count(*) > 1) ORDER BY 1, 2"
        )
    ).all()
    if rows:
        groups: dict[str, list[str]] = {}
        for low, code in rows:
            groups.setdefault(low, []).append(code)
        listed = "; ".join(" = ".join(codes) for codes in groups.values())
        raise RuntimeError(
            "subject codes must be unique ignoring case, and these differ only in case: "
            f"{listed}. Rename one of each (assistlab or PATCH /api/v1/subjects/{{id}}) and upgrade again."
        )


def upgrade() -> None:
    conn = op.get_bind()
    _refuse_case_duplicates(conn)
    # Plain ALTER TABLE ADD COLUMN / CREATE INDEX, which SQLite runs in place: a batch
    # "move and copy" of sessions would drop the table, and with foreign keys on, SQLite
    # deletes its trials and their answers (ON DELETE CASCADE) on the way.
    op.add_column("sessions", sa.Column("pilot", sa.Boolean(), server_default=sa.false(), nullable=False))
    op.add_column("sessions", sa.Column("allocation_row", sa.Integer(), nullable=True))
    op.add_column("sessions", sa.Column("consent_waived", sa.Boolean(), server_default=sa.false(), nullable=False))
    op.add_column("responses", sa.Column("answered_at", app.db.UTCDateTime(timezone=True), nullable=True))
    op.execute("UPDATE responses SET answered_at = created_at")
    op.create_index("uq_subjects_code_lower", "subjects", [sa.text("lower(code)")], unique=True)

    sessions = sa.table(
        "sessions",
        sa.column("id", sa.Integer),
        sa.column("operator", sa.String),
        sa.column("schedule", app.db.JSONType),
        sa.column("allocation_row", sa.Integer),
    )
    for sid, operator, schedule in conn.execute(sa.select(sessions.c.id, sessions.c.operator, sessions.c.schedule)):
        if isinstance(schedule, str):
            schedule = json.loads(schedule)
        row = (schedule or {}).get("latin_row")
        if operator == "person" and row is not None:
            conn.execute(sa.update(sessions).where(sessions.c.id == sid).values(allocation_row=int(row)))
    op.execute("UPDATE trials SET state = 'superseded' WHERE superseded AND state = 'awaiting_responses'")


def downgrade() -> None:
    op.execute("UPDATE trials SET state = 'awaiting_responses' WHERE state = 'superseded'")
    op.drop_index("uq_subjects_code_lower", table_name="subjects")
    op.drop_column("responses", "answered_at")  # SQLite >= 3.35 drops a column in place
    op.drop_column("sessions", "consent_waived")
    op.drop_column("sessions", "allocation_row")
    op.drop_column("sessions", "pilot")
