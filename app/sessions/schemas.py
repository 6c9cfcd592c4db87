"""API schemas of sessions and trials."""

from __future__ import annotations

import datetime as dt
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from app.validation import Text
from sim_backend.force_calibration import REFERENCE_MASS_RANGE_KG

SessionStatus = Literal["scheduled", "running", "paused", "complete", "abandoned"]
TrialState = Literal["pending", "running", "awaiting_responses", "complete", "faulted", "skipped", "superseded"]


class SessionCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    subject_id: int = Field(gt=0, le=2**31 - 1)
    operator: Literal["person", "virtual"] = Field(
        default="person", description="'virtual': a sim_backend VirtualSubject also answers the instruments"
    )
    pilot: bool = Field(
        default=False,
        description="a pilot session: takes no counterbalancing row and is left out of the analysis by default",
    )


class SessionAbandon(BaseModel):
    model_config = ConfigDict(extra="forbid")

    reason: Text = Field(min_length=1, max_length=2000)


class TrialRerun(BaseModel):
    model_config = ConfigDict(extra="forbid")

    reason: Text = Field(default="", max_length=2000)


class Metrics(BaseModel):
    peak_load_force: float | None = Field(description="N")
    peak_velocity: float | None = Field(description="m/s")
    peak_acceleration: float | None = Field(description="m/s²")
    peak_displacement: float | None = Field(description="m")
    time_peak_load_force: float | None = None
    time_peak_velocity: float | None = None
    time_peak_acceleration: float | None = None
    time_peak_displacement: float | None = None
    lag_plf_to_peak_displacement: float | None = Field(default=None, description="s")
    movement_onset: float | None = Field(default=None, description="s")


class LiftFidelityPublic(BaseModel):
    """One lift's check in a rendered comparison (the trial's figures are the standard lift's)."""

    model_config = ConfigDict(extra="allow")

    role: str = Field(description="standard | comparison")
    flagged: bool
    reasons: list[str]


class FidelityPublic(BaseModel):
    """What the rig rendered, checked against what the protocol commanded (docs/rig.md).

    A figure is None when the trial had too little motion to estimate it.
    """

    model_config = ConfigDict(extra="allow")

    apparent_m1_kg: float | None = Field(default=None, description="apparent inertia, kg")
    apparent_friction_n: float | None = Field(default=None, description="apparent resistance, N")
    apparent_amplitude_kg: float | None = Field(default=None, description="exponential laws: apparent amplitude, kg")
    apparent_rate_per_s: float | None = Field(default=None, description="exponential laws: apparent rate, 1/s")
    commanded_m1_kg: float | None = Field(default=None, description="m1 the protocol commanded, kg")
    commanded_friction_n: float | None = Field(default=None, description="resistance the protocol commanded, N")
    latency_ms: float | None = Field(default=None, description="commanded to measured velocity, ms")
    tracking_rms: float | None = Field(default=None, description="RMS of commanded − measured velocity, m/s")
    late_samples: int | None = Field(default=None, description="missed or late samples (the loop's own counts)")
    force_gain: float | None = Field(
        default=None, description="the force sensor's gain (sensed / true) from the session's force calibration"
    )
    force_calibrated_at: str | None = Field(default=None, description="when that calibration was taken (ISO 8601, UTC)")
    calibration_missing: bool | None = Field(
        default=None, description="the session has no force calibration: the sensor's gain is unchecked"
    )
    flagged: bool = Field(description="a figure passed its threshold (the protocol's fidelity section)")
    reasons: list[str] = Field(default_factory=list, description="which figure passed which threshold")
    lifts: list[LiftFidelityPublic] | None = Field(
        default=None, description="rendered comparisons: each lift's check (flagged if either is)"
    )


class ResponsePublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    trial_id: int
    kind: str
    criterion: str | None
    value: float | None
    reference_kg: float | None
    judgement: str | None
    idempotency_key: str
    created_at: dt.datetime
    answered_at: dt.datetime | None = Field(description="when the subject answered (the tablet's tap, offline too)")


class TrialPublic(BaseModel):
    id: int
    session_id: int
    slot: int
    attempt: int
    state: TrialState
    superseded: bool
    condition_key: str
    condition: dict[str, Any]
    repetition: int
    fault_reason: str | None
    started_at: dt.datetime | None
    ended_at: dt.datetime | None
    completed_at: dt.datetime | None
    metrics: Metrics | None
    n_samples: int | None
    stimulus: dict[str, Any] | None = Field(
        default=None,
        description="adaptive protocols: what the trial presents (condition_key, method, comparison, index, "
        "track, level_kg, interval, reference_label, series), fixed when it starts running",
    )
    fidelity: FidelityPublic | None = Field(
        default=None, description="the stimulus-fidelity check of the run (None until the trial has run)"
    )
    provenance: dict[str, Any] | None = None
    responses: list[ResponsePublic] | None = None


class SessionPublic(BaseModel):
    id: int
    experiment_id: int
    subject_id: int
    subject_code: str
    subject_index: int
    operator: str
    pilot: bool
    allocation_row: int | None = Field(description="the Latin / Williams row this session holds (None: holds none)")
    consent_waived: bool
    seed: int
    status: SessionStatus
    current_slot: int
    n_slots: int
    slots_complete: int
    schedule_sha256: str
    schedule: dict[str, Any]
    abandon_reason: str | None
    created_at: dt.datetime
    started_at: dt.datetime | None
    ended_at: dt.datetime | None
    trials: list[TrialPublic]


class ForceCalibrationCreate(BaseModel):
    """A force calibration: the mass of the reference weight on the handle."""

    model_config = ConfigDict(extra="forbid")

    reference_mass_kg: float = Field(
        strict=True,  # a number: not true, not "0.5" (the runner's form parses its text first)
        ge=REFERENCE_MASS_RANGE_KG[0],
        le=REFERENCE_MASS_RANGE_KG[1],
        allow_inf_nan=False,
        description="mass of the reference weight, kg (as weighed on a scale)",
    )


class ForceCalibrationPublic(BaseModel):
    """A force calibration's readings and the force sensor's gain they give."""

    model_config = ConfigDict(from_attributes=True)

    id: int
    session_id: int
    reference_mass_kg: float
    gain: float = Field(description="sensed / true force: (loaded_n − tare_n) / (reference_mass_kg · g)")
    loaded_n: float = Field(description="mean reading with the weight on, N")
    tare_n: float = Field(description="mean reading with nothing on, N")
    noise_n: float = Field(description="SD of the loaded readings, N")
    loaded_samples: int
    tare_samples: int
    rig_mode: str
    created_by: str
    created_at: dt.datetime
