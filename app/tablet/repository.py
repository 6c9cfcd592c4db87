"""Queries of pairing tokens and tablet devices."""

from __future__ import annotations

import datetime as dt

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from app.tablet.models import PairingToken, TabletDevice


def get_device_by_hash(db: Session, token_hash: str) -> TabletDevice | None:
    return db.scalars(select(TabletDevice).where(TabletDevice.token_hash == token_hash)).first()


def touch_device(db: Session, device_id: int, now: dt.datetime) -> None:
    db.execute(update(TabletDevice).where(TabletDevice.id == device_id).values(last_seen_at=now))


def active_devices(db: Session, session_id: int, now: dt.datetime) -> list[TabletDevice]:
    return list(
        db.scalars(
            select(TabletDevice)
            .where(
                TabletDevice.session_id == session_id,
                TabletDevice.revoked_at.is_(None),
                TabletDevice.expires_at > now,
            )
            .order_by(TabletDevice.id)
        )
    )


def pairing_by_token_hash(db: Session, token_hash: str, *, for_update: bool = False) -> PairingToken | None:
    stmt = select(PairingToken).where(PairingToken.token_hash == token_hash)
    if for_update:
        stmt = stmt.with_for_update()
    return db.scalars(stmt).first()


def pairing_by_code_hash(db: Session, code_hash: str, *, for_update: bool = False) -> PairingToken | None:
    stmt = select(PairingToken).where(PairingToken.code_hash == code_hash)
    if for_update:
        stmt = stmt.with_for_update()
    return db.scalars(stmt).first()


def code_hash_taken(db: Session, code_hash: str) -> bool:
    return db.scalar(select(PairingToken.id).where(PairingToken.code_hash == code_hash)) is not None
