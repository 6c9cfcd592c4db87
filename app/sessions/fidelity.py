"""A trial's stimulus-fidelity record: what the rig rendered, checked against what the protocol commanded.

`sim_backend.fidelity.estimate_fidelity` does the numbers; this module feeds it a run's
stored samples (so a record computed when the trial is stored and one recomputed later
from the database agree), the trial's commanded model, the protocol's thresholds and the loop's counts,
and shapes the record stored in ``trials.fidelity``. A rendered-comparison trial (two
lifts) checks both lifts: its figures are the standard lift's (comparable with every
other trial of the condition), it is flagged if either lift is, and ``lifts`` holds each
lift's own record.

The force sensor's gain comes from the session's force calibration with a reference
weight (`app.sessions.calibration`), not from the trial's samples: `with_force_gain`
adds it to a record (``force_gain``, ``force_calibrated_at``, ``calibration_missing``)
and flags the trial when it is off by more than the protocol's ``force_gain_rel``.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from app.audit import service as audit
from app.db import Database
from app.errors import Invalid
from app.experiments import service as experiments
from app.protocols import AdaptiveStimulus, Protocol, rendered_lifts
from app.sessions import repository as repo
from app.sessions import rig
from sim_backend import AssistParams, SimResult
from sim_backend.fidelity import UNFLAGGED, FidelityThresholds, estimate_fidelity
from sim_backend.params import MassLaw

#: The figures every record has (None where a trial had too little motion to tell).
FIGURES = (
    "apparent_m1_kg",
    "apparent_friction_n",
    "apparent_amplitude_kg",
    "apparent_rate_per_s",
    "commanded_m1_kg",
    "commanded_friction_n",
    "latency_ms",
    "tracking_rms",
    "late_samples",
    "force_gain",
    "force_calibrated_at",
    "calibration_missing",
)
#: The samples a result needs: the rig's signal names.
_ARRAYS = ("t", "force", "xd", "vd", "x", "v", "vc", "m1", "a")


def thresholds_of(protocol: Protocol) -> FidelityThresholds:
    """The protocol's fidelity thresholds (its ``fidelity`` section) for the estimator."""
    return FidelityThresholds(**protocol.fidelity.model_dump())


def loop_counts(provenance: Mapping[str, Any] | None) -> dict[str, int]:
    """The loop's own counts of missed and late samples, from a run's provenance.

    ``timing`` is the real-time loop's (`sim_backend.realtime_loop.TimingStats`): deadline
    misses, samples that never came, steps begun over 1 ms late; ``link`` the UDP rig's
    counters (datagrams dropped, answers that came late). An instant simulation has
    neither: no counts.
    """
    counts: dict[str, int] = {}
    timing = (provenance or {}).get("timing") or {}
    for name in ("misses", "sample_timeouts", "steps_late_over_1ms"):
        if isinstance(timing.get(name), int):
            counts[name] = int(timing[name])
    link = (provenance or {}).get("link") or {}
    for name in ("dropped", "late"):
        if isinstance(link.get(name), int):
            counts[f"link_{name}"] = int(link[name])
    return counts


def check_run(
    result: SimResult,
    params: AssistParams,
    law: MassLaw,
    protocol: Protocol,
    provenance: Mapping[str, Any] | None,
) -> dict[str, Any]:
    """The fidelity record of one run (one lift): the estimator's figures, flagged and reasons."""
    fidelity = estimate_fidelity(
        result, params, law, loop_counts=loop_counts(provenance), thresholds=thresholds_of(protocol)
    )
    return fidelity.to_dict()


def combine_lifts(records: list[tuple[str, dict[str, Any]]]) -> dict[str, Any]:
    """A rendered comparison's record from its lifts' ``(role, record)``: the standard's
    figures, flagged if any lift is, each reason prefixed by its lift."""
    standard = next((r for role, r in records if role == "standard"), records[0][1])
    reasons = [f"{role} lift: {reason}" for role, r in records for reason in r.get("reasons") or ()]
    return {
        **{k: standard.get(k) for k in FIGURES},
        "identifiable": standard.get("identifiable"),
        "flagged": any(bool(r.get("flagged")) for _, r in records),
        "reasons": reasons,
        "lifts": [{"role": role, **r} for role, r in records],
    }


#: The start of a reason the force calibration gave (replaced when the gain is applied again).
FORCE_GAIN_REASON = "force gain "


@dataclass(frozen=True)
class CalibrationSnapshot:
    """What a trial's record takes from a force calibration."""

    id: int
    gain: float
    reference_mass_kg: float
    at: dt.datetime

    @classmethod
    def of(cls, calibration: Any) -> CalibrationSnapshot:
        return cls(
            int(calibration.id), float(calibration.gain), float(calibration.reference_mass_kg), calibration.created_at
        )

    @property
    def at_text(self) -> str:
        return self.at.astimezone(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")


def calibration_for(calibrations: list[CalibrationSnapshot], when: dt.datetime | None) -> CalibrationSnapshot | None:
    """The calibration a trial run at ``when`` uses: the latest taken before it, else the
    session's first (the gain is the sensor's, so it holds for the trials before it too);
    None for a session without one. ``calibrations`` oldest first."""
    if not calibrations:
        return None
    before = [c for c in calibrations if when is not None and c.at <= when]
    return before[-1] if before else calibrations[0]


def with_force_gain(
    record: dict[str, Any] | None, calibration: CalibrationSnapshot | None, limit: float
) -> dict[str, Any] | None:
    """The record with the force gain of ``calibration`` (None: calibration missing, not
    flagged for it), flagged when |gain − 1| > ``limit``; a gain applied before is replaced."""
    if record is None:
        return None
    out = dict(record)
    reasons = [r for r in out.get("reasons") or () if not r.startswith(FORCE_GAIN_REASON)]
    if calibration is None:
        out.update(force_gain=None, force_calibrated_at=None, calibration_missing=True)
    else:
        gain = calibration.gain
        out.update(force_gain=gain, force_calibrated_at=calibration.at.isoformat(), calibration_missing=False)
        if abs(gain - 1.0) > limit:
            reasons.append(
                f"{FORCE_GAIN_REASON}{gain:.2f} (calibrated {calibration.at_text} with "
                f"{calibration.reference_mass_kg:g} kg) is off by {abs(gain - 1.0) * 100:.0f} %, "
                f"over the limit of {limit * 100:g} %"
            )
    out["reasons"] = reasons
    # every reason flags but the estimator's "not enough motion" or "not identifiable"
    # (a lift's is prefixed)
    out["flagged"] = any(not r.endswith(UNFLAGGED) for r in reasons) or any(
        bool(lift.get("flagged")) for lift in out.get("lifts") or ()
    )
    return out


def result_of(signals: Mapping[str, np.ndarray], start: int = 0, stop: int | None = None) -> SimResult:
    """Stored samples (``rig.decode_signals``) back as a result, from ``start`` to ``stop``."""
    return SimResult(**{name: np.asarray(signals[name][start:stop], dtype=np.float64) for name in _ARRAYS})


def check_stored(
    protocol: Protocol,
    condition: dict[str, Any],
    stimulus: dict[str, Any] | None,
    signals: Mapping[str, np.ndarray],
    provenance: Mapping[str, Any] | None,
    calibration: CalibrationSnapshot | None = None,
) -> dict[str, Any] | None:
    """The record of a stored trial, recomputed from its samples; None without two samples.

    A rendered comparison's signal holds its two lifts one after the other; each lift's
    sample count and loop counts are in ``provenance["lifts"]``. ``calibration``: the
    session's force calibration for the trial (`calibration_for`).
    """
    record = _check_signals(protocol, condition, stimulus, signals, provenance)
    return with_force_gain(record, calibration, protocol.fidelity.force_gain_rel)


def _check_signals(
    protocol: Protocol,
    condition: dict[str, Any],
    stimulus: dict[str, Any] | None,
    signals: Mapping[str, np.ndarray],
    provenance: Mapping[str, Any] | None,
) -> dict[str, Any] | None:
    if len(signals["t"]) < 2:
        return None
    if stimulus is not None and stimulus.get("comparison") == "rendered":
        lifts = (provenance or {}).get("lifts") or []
        masses = rendered_lifts(protocol, AdaptiveStimulus.from_dict(stimulus))
        records = []
        start = 0
        for lift, mass in zip(lifts, masses, strict=False):
            n = int(lift.get("n_samples") or 0)
            if n < 2:
                break
            lifted = rig.lift_condition(condition, mass)
            part = result_of(signals, start, start + n)
            part.t[:] += signals["t"][0] - part.t[0]  # each lift's clock from its own start
            records.append(
                (
                    str(lift.get("role")),
                    check_run(part, rig.assist_params(protocol, lifted), rig.mass_law(lifted), protocol, lift),
                )
            )
            start += n
        return combine_lifts(records) if records else None
    return check_run(
        result_of(signals), rig.assist_params(protocol, condition), rig.mass_law(condition), protocol, provenance
    )


def check_outcome(
    protocol: Protocol,
    condition: dict[str, Any],
    stimulus: dict[str, Any] | None,
    outcome: rig.RunOutcome,
    calibration: CalibrationSnapshot | None = None,
) -> dict[str, Any] | None:
    """The record of a finished run (`rig.RunOutcome`), before it is stored; None without samples.

    CPU work (a few milliseconds): the runner does it before the write transaction.
    """
    if outcome.signals is None:
        return None
    signals = rig.decode_signals(outcome.signals, rig.SIGNALS_ENCODING)
    return check_stored(protocol, condition, stimulus, signals, outcome.provenance, calibration)


# --- the service: listing and recomputing an experiment's records --------------------------


@dataclass(frozen=True)
class TrialFidelity:
    """One run attempt's fidelity record (None: not checked yet) with what names it."""

    trial_id: int
    session_id: int
    subject_code: str
    pilot: bool
    slot: int
    attempt: int
    state: str
    superseded: bool
    condition_key: str
    fidelity: dict[str, Any] | None

    @property
    def flagged(self) -> bool:
        return bool(self.fidelity and self.fidelity.get("flagged"))


def experiment_fidelity(
    db: Session, experiment_id: int, *, include_pilots: bool = True, analysed_only: bool = False
) -> list[TrialFidelity]:
    """Every attempt of the experiment with stored samples, with its fidelity record and
    condition key, in session and slot order (404 for an unknown experiment). An imported
    trial (no samples) is not among them.

    ``analysed_only``: the attempts the analysis uses (complete, not superseded); with
    ``include_pilots=False`` also what it uses by default. The report's stimulus-fidelity
    section reads this.
    """
    experiments.get_experiment(db, experiment_id)
    return [
        TrialFidelity(
            r.trial_id,
            r.session_id,
            r.subject_code,
            bool(r.pilot),
            r.slot,
            r.attempt,
            r.state,
            bool(r.superseded),
            r.condition_key,
            r.fidelity,
        )
        for r in repo.fidelity_rows(db, experiment_id, include_pilots=include_pilots, analysed_only=analysed_only)
    ]


@dataclass(frozen=True)
class SessionCalibration:
    """A session of the experiment and its latest force calibration (None: not calibrated)."""

    session_id: int
    subject_code: str
    calibration: CalibrationSnapshot | None


def session_calibrations(rows: list[TrialFidelity], db: Session, experiment_id: int) -> list[SessionCalibration]:
    """The sessions of ``rows`` (in first-seen order), each with its latest force calibration."""
    latest: dict[int, CalibrationSnapshot] = {}
    for c in repo.experiment_force_calibrations(db, experiment_id):
        latest[c.session_id] = CalibrationSnapshot.of(c)
    seen: dict[int, SessionCalibration] = {}
    for row in rows:
        if row.session_id not in seen:
            seen[row.session_id] = SessionCalibration(row.session_id, row.subject_code, latest.get(row.session_id))
    return list(seen.values())


@dataclass
class FidelityCount:
    """Attempts checked and flagged (and not checked yet) in one group."""

    checked: int = 0
    flagged: int = 0
    unchecked: int = 0

    def add(self, row: TrialFidelity) -> None:
        if row.fidelity is None:
            self.unchecked += 1
            return
        self.checked += 1
        self.flagged += row.flagged


def fidelity_counts(rows: list[TrialFidelity], key: Callable[[TrialFidelity], Any]) -> dict[Any, FidelityCount]:
    """The rows' counts grouped by ``key(row)`` (e.g. the subject, the condition), in first-seen order."""
    out: dict[Any, FidelityCount] = {}
    for row in rows:
        out.setdefault(key(row), FidelityCount()).add(row)
    return out


#: Trials checked per transaction when recomputing (each read, checked, then written).
RECOMPUTE_BATCH = 50


@dataclass
class Recomputed:
    """What `recompute_fidelity` did."""

    checked: int = 0
    flagged: int = 0
    without_samples: int = 0


def recompute_fidelity(
    database: Database,
    experiment_id: int,
    *,
    actor: str,
    everything: bool = False,
    batch: int = RECOMPUTE_BATCH,
) -> Recomputed:
    """Check the experiment's stored trials again from their samples and store the records.

    Trials without a record only, or every trial with samples (``everything``). ``batch``
    trials at a time: each batch is read in a read transaction, checked outside any
    transaction (CPU work), and written in a short write transaction of its own with one
    audit event (``trial.fidelity``: the trials and those flagged), so a long recompute
    never holds the write turn while it computes.
    """
    if batch < 1:
        raise Invalid("batch", "must be >= 1")
    with database.unit_of_work(write=False) as db:
        protocol = experiments.protocol_of(db, experiment_id)
        calibrations: dict[int, list[CalibrationSnapshot]] = {}
        for c in repo.experiment_force_calibrations(db, experiment_id):
            calibrations.setdefault(c.session_id, []).append(CalibrationSnapshot.of(c))
    done = Recomputed()
    after_id = 0
    while True:
        with database.unit_of_work(write=False) as db:
            trials = repo.trials_to_check(db, experiment_id, everything=everything, after_id=after_id, limit=batch)
            work = [
                (
                    t.id,
                    dict(t.condition),
                    t.stimulus,
                    t.signals,
                    t.signals_encoding,
                    t.provenance,
                    calibration_for(calibrations.get(t.session_id, []), t.started_at),
                )
                for t in trials
            ]
        if not work:
            return done
        after_id = work[-1][0]
        records: dict[int, dict[str, Any]] = {}
        for trial_id, condition, stimulus, blob, encoding, provenance, calibration in work:
            record = None
            if blob is not None and encoding is not None:
                signals = rig.decode_signals(blob, encoding)
                record = check_stored(protocol, condition, stimulus, signals, provenance, calibration)
            if record is None:
                done.without_samples += 1
            else:
                records[trial_id] = record
        if not records:
            continue
        with database.unit_of_work(write=True) as db:
            for trial in repo.lock_trials(db, list(records)):
                trial.fidelity = records[trial.id]
            db.flush()
            flagged = sorted(i for i, r in records.items() if r.get("flagged"))
            audit.record(
                db,
                actor=actor,
                action="trial.fidelity",
                entity="experiment",
                entity_id=experiment_id,
                after={"trials": sorted(records), "flagged": flagged, "everything": everything},
            )
        done.checked += len(records)
        done.flagged += len(flagged)
