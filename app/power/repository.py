"""Queries of the power runs."""

from __future__ import annotations

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.power.models import PowerRun


def latest(db: Session, experiment_id: int) -> PowerRun | None:
    return db.scalars(
        select(PowerRun).where(PowerRun.experiment_id == experiment_id).order_by(PowerRun.id.desc()).limit(1)
    ).first()


def get(db: Session, run_id: int) -> PowerRun | None:
    return db.get(PowerRun, run_id)
