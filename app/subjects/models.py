"""The subjects table. No names or contact data are stored here on purpose."""

from __future__ import annotations

import datetime as dt

from sqlalchemy import ForeignKey, Index, String, Text, func
from sqlalchemy.orm import Mapped, mapped_column

from app.db import Base, UTCDateTime, utcnow


class Subject(Base):
    __tablename__ = "subjects"

    id: Mapped[int] = mapped_column(primary_key=True)
    code: Mapped[str] = mapped_column(String(40), unique=True)
    age: Mapped[int | None]
    sex: Mapped[str | None] = mapped_column(String(20))
    handedness: Mapped[str | None] = mapped_column(String(20))
    notes: Mapped[str] = mapped_column(Text, default="")
    consent_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime())
    consent_by: Mapped[str | None] = mapped_column(String(120))
    # Who registered the subject: with the members of the subject's experiments, the one
    # who may read its notes and change it (docs/access.md).
    registered_by: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"))
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utcnow)
    updated_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utcnow, onupdate=utcnow)


# s01 and S01 are one subject: codes are unique ignoring case.
Index("uq_subjects_code_lower", func.lower(Subject.code), unique=True)
