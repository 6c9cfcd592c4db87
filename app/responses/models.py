"""The responses table."""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import Float, ForeignKey, String, UniqueConstraint
from sqlalchemy.orm import Mapped, mapped_column

from app.db import Base, UTCDateTime, utcnow

RESPONSE_KINDS = ("maneuverability", "performance", "weight_judgement", "weight_estimate", "interval_judgement")


class Response(Base):
    __tablename__ = "responses"
    # The idempotency key is unique per session: a retry finds the first row.
    __table_args__ = (UniqueConstraint("session_id", "idempotency_key"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"), index=True)
    trial_id: Mapped[int] = mapped_column(ForeignKey("trials.id", ondelete="CASCADE"), index=True)
    idempotency_key: Mapped[str] = mapped_column(String(200))
    payload_sha256: Mapped[str] = mapped_column(String(64))
    kind: Mapped[str] = mapped_column(String(30))
    criterion: Mapped[str | None] = mapped_column(String(60))
    value: Mapped[float | None] = mapped_column(Float)
    reference_kg: Mapped[float | None] = mapped_column(Float)
    # weight_judgement: heavier/same/lighter; interval_judgement: the lift that felt heavier (first/second).
    judgement: Mapped[str | None] = mapped_column(String(20))
    actor: Mapped[str] = mapped_column(String(120))
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utcnow)
    # When the subject tapped it (an offline tablet sends it later: created_at is the upload).
    # Set on every new answer; nullable only because SQLite cannot add a NOT NULL column in place.
    answered_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime(), default=utcnow)
    retracted_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime())


def answer_dict(r: Response) -> dict[str, Any]:
    """A stored response back in its API body form."""
    if r.kind == "maneuverability":
        return {"kind": r.kind, "value": int(r.value)}
    if r.kind == "performance":
        return {"kind": r.kind, "criterion": r.criterion, "value": int(r.value)}
    if r.kind == "weight_judgement":
        return {"kind": r.kind, "reference_kg": r.reference_kg, "judgement": r.judgement}
    if r.kind == "interval_judgement":
        return {"kind": r.kind, "heavier": r.judgement}
    return {"kind": r.kind, "value_kg": r.value}
