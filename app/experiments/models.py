"""The experiments table and its members (who may see and run each experiment)."""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import CheckConstraint, ForeignKey, String, Text
from sqlalchemy.orm import Mapped, mapped_column

from app.db import Base, JSONType, UTCDateTime, utcnow

EXPERIMENT_STATUSES = ("draft", "active", "closed")
#: The status of an import's holding experiment (`create_holding_experiment`): listed and
#: found by nobody; its sessions move to the import's target when the import is published.
IMPORTING = "importing"
#: A member's role on an experiment, weakest first (docs/access.md).
MEMBER_ROLES = ("viewer", "experimenter", "owner")


class Experiment(Base):
    __tablename__ = "experiments"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    description: Mapped[str] = mapped_column(Text, default="")
    protocol: Mapped[dict[str, Any]] = mapped_column(JSONType)
    protocol_sha256: Mapped[str] = mapped_column(String(64))
    preset: Mapped[str | None] = mapped_column(String(60))
    status: Mapped[str] = mapped_column(String(20), default="draft")
    rig_profile: Mapped[dict[str, Any] | None] = mapped_column(JSONType)
    created_by: Mapped[str] = mapped_column(String(120))
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utcnow)
    updated_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utcnow, onupdate=utcnow)


class ExperimentMember(Base):
    """A user's role on one experiment: ``viewer`` reads, ``experimenter`` also runs sessions,
    ``owner`` also changes the experiment and its members. Admins need no membership."""

    __tablename__ = "experiment_members"
    __table_args__ = (CheckConstraint("role IN ('viewer', 'experimenter', 'owner')", name="role"),)

    experiment_id: Mapped[int] = mapped_column(ForeignKey("experiments.id", ondelete="CASCADE"), primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"), primary_key=True, index=True)
    role: Mapped[str] = mapped_column(String(20))
    added_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utcnow)
    added_by: Mapped[str] = mapped_column(String(120))
