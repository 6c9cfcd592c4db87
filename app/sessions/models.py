"""The sessions and trials tables."""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import BigInteger, Float, ForeignKey, Index, Integer, LargeBinary, String, Text, UniqueConstraint, false
from sqlalchemy.orm import Mapped, deferred, mapped_column, relationship

from app.db import Base, JSONType, UTCDateTime, utcnow

SESSION_STATUSES = ("scheduled", "running", "paused", "complete", "abandoned")
# "skipped": a slot of an adaptive condition whose run finished before it (never run).
# "superseded": an attempt re-run while it was awaiting responses (it no longer awaits any).
TRIAL_STATES = ("pending", "running", "awaiting_responses", "complete", "faulted", "skipped", "superseded")
#: The fault of a run lost with its process (reaped as stale): the rig never said the
#: setting faulted it, so an optimize search may propose the setting again.
LOST_RUN_FAULT = "the run did not finish (server restarted or rig process lost); re-run the trial"
# The derived metrics kept as columns, in the order sim_backend names them.
METRIC_COLUMNS = (
    "peak_load_force",
    "peak_velocity",
    "peak_acceleration",
    "peak_displacement",
    "time_peak_load_force",
    "time_peak_velocity",
    "time_peak_acceleration",
    "time_peak_displacement",
    "lag_plf_to_peak_displacement",
    "movement_onset",
)


class ExperimentSession(Base):
    __tablename__ = "sessions"
    __table_args__ = (UniqueConstraint("experiment_id", "subject_id"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    experiment_id: Mapped[int] = mapped_column(ForeignKey("experiments.id", ondelete="RESTRICT"), index=True)
    subject_id: Mapped[int] = mapped_column(ForeignKey("subjects.id", ondelete="RESTRICT"), index=True)
    # Enrolment order within the experiment: picks the row of a Latin square.
    subject_index: Mapped[int] = mapped_column(Integer)
    seed: Mapped[int] = mapped_column(BigInteger)
    schedule: Mapped[list[dict[str, Any]]] = mapped_column(JSONType)
    schedule_sha256: Mapped[str] = mapped_column(String(64))
    status: Mapped[str] = mapped_column(String(20), default="scheduled")
    current_slot: Mapped[int] = mapped_column(Integer, default=0)
    operator: Mapped[str] = mapped_column(String(20), default="person")  # person | virtual
    # A pilot session takes no counterbalancing row and is left out of the analysis by default.
    pilot: Mapped[bool] = mapped_column(default=False, server_default=false())
    # The Latin / Williams row this session holds (app/sessions/allocation.py); None for
    # virtual and pilot sessions and for designs without rows.
    allocation_row: Mapped[int | None] = mapped_column(Integer)
    # Started without recorded consent because the protocol waives it (also in the audit).
    consent_waived: Mapped[bool] = mapped_column(default=False, server_default=false())
    created_by: Mapped[str] = mapped_column(String(120))
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utcnow)
    started_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime())
    ended_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime())
    abandon_reason: Mapped[str | None] = mapped_column(Text)

    trials: Mapped[list[Trial]] = relationship(
        back_populates="session", lazy="raise", order_by="(Trial.slot, Trial.attempt)"
    )


class Trial(Base):
    __tablename__ = "trials"
    __table_args__ = (
        UniqueConstraint("session_id", "slot", "attempt"),
        Index("ix_trials_state", "state"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"), index=True)
    slot: Mapped[int] = mapped_column(Integer)
    attempt: Mapped[int] = mapped_column(Integer, default=1)
    condition_key: Mapped[str] = mapped_column(String(200))
    condition: Mapped[dict[str, Any]] = mapped_column(JSONType)
    repetition: Mapped[int] = mapped_column(Integer, default=0)
    trial_seed: Mapped[int] = mapped_column(BigInteger)
    state: Mapped[str] = mapped_column(String(30), default="pending")
    fault_reason: Mapped[str | None] = mapped_column(Text)
    superseded: Mapped[bool] = mapped_column(default=False)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utcnow)
    started_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime())
    ended_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime())
    completed_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime())

    peak_load_force: Mapped[float | None] = mapped_column(Float)
    peak_velocity: Mapped[float | None] = mapped_column(Float)
    peak_acceleration: Mapped[float | None] = mapped_column(Float)
    peak_displacement: Mapped[float | None] = mapped_column(Float)
    time_peak_load_force: Mapped[float | None] = mapped_column(Float)
    time_peak_velocity: Mapped[float | None] = mapped_column(Float)
    time_peak_acceleration: Mapped[float | None] = mapped_column(Float)
    time_peak_displacement: Mapped[float | None] = mapped_column(Float)
    lag_plf_to_peak_displacement: Mapped[float | None] = mapped_column(Float)
    movement_onset: Mapped[float | None] = mapped_column(Float)

    n_samples: Mapped[int | None] = mapped_column(Integer)
    signals_encoding: Mapped[str | None] = mapped_column(String(40))
    signals: Mapped[bytes | None] = deferred(mapped_column(LargeBinary))
    provenance: Mapped[dict[str, Any] | None] = mapped_column(JSONType)
    # Adaptive protocols: what the trial presents (app.protocols.AdaptiveStimulus.to_dict),
    # fixed when it starts running.
    stimulus: Mapped[dict[str, Any] | None] = mapped_column(JSONType)
    # What the rig rendered, checked against what the protocol commanded
    # (app.sessions.fidelity); None until the trial has run.
    fidelity: Mapped[dict[str, Any] | None] = mapped_column(JSONType)

    session: Mapped[ExperimentSession] = relationship(back_populates="trials", lazy="raise")


class ForceCalibration(Base):
    """A force calibration of the rig with a reference weight, taken during a session.

    The fidelity check of the session's trials reads the latest one taken before each
    trial (the session's first for trials before it): the gain is the sensor's.
    """

    __tablename__ = "force_calibrations"

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"), index=True)
    reference_mass_kg: Mapped[float] = mapped_column(Float)
    # sensed / true force: (loaded_n − tare_n) / (reference_mass_kg · g)
    gain: Mapped[float] = mapped_column(Float)
    loaded_n: Mapped[float] = mapped_column(Float)
    tare_n: Mapped[float] = mapped_column(Float)
    noise_n: Mapped[float] = mapped_column(Float)
    loaded_samples: Mapped[int] = mapped_column(Integer)
    tare_samples: Mapped[int] = mapped_column(Integer)
    rig_mode: Mapped[str] = mapped_column(String(20))
    created_by: Mapped[str] = mapped_column(String(120))
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utcnow)
