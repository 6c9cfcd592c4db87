"""The power analyses of an experiment: what was asked, how far it got, and its result."""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import BigInteger, Boolean, CheckConstraint, Float, ForeignKey, String, Text
from sqlalchemy.orm import Mapped, mapped_column

from app.db import Base, JSONType, UTCDateTime, utcnow

POWER_STATUSES = ("running", "complete", "cancelled", "failed")


class PowerRun(Base):
    """One power analysis of an experiment's protocol (the newest is the stored result)."""

    __tablename__ = "power_runs"
    __table_args__ = (
        CheckConstraint("status IN ('running', 'complete', 'cancelled', 'failed')", name="status"),
        CheckConstraint("studies >= 1", name="studies"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    experiment_id: Mapped[int] = mapped_column(ForeignKey("experiments.id", ondelete="CASCADE"), index=True)
    status: Mapped[str] = mapped_column(String(20), default="running")
    subjects: Mapped[list[int]] = mapped_column(JSONType)
    studies: Mapped[int]
    alpha: Mapped[float]
    seed: Mapped[int] = mapped_column(BigInteger)
    #: an assumed relative PSE change per mass set (adaptive protocols; 0: the cohort's model)
    pse_shift: Mapped[float] = mapped_column(Float, default=0.0, server_default="0")
    studies_done: Mapped[int] = mapped_column(default=0)
    cancel_requested: Mapped[bool] = mapped_column(Boolean, default=False)
    result: Mapped[dict[str, Any] | None] = mapped_column(JSONType)
    error: Mapped[str | None] = mapped_column(Text)
    requested_by: Mapped[str] = mapped_column(String(120))
    started_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utcnow)
    #: when the job last reported (its heartbeat); the time left is estimated from it
    updated_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utcnow)
    #: when the first studies were done (the cluster is up): the rate is counted from here
    first_progress_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime())
    first_progress_done: Mapped[int] = mapped_column(default=0)
    finished_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime())
