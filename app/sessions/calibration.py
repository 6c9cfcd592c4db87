"""The force calibration of a session's rig: a reference weight on the sensor, the gain stored and checked.

A mis-scaled force sensor cannot be seen in a trial's own signals (the controller moves
the slider for the force it measures), so the stimulus-fidelity check takes the
sensor's gain from this calibration instead (docs/rig.md, "Force calibration"). Taking
one is three steps, so the rig works outside any transaction: `prepare` reads what rig
the session runs on, `measure` takes the readings (about 1.5 s, no database), and
`record` stores the result in the request's write transaction, audited, and gives the
gain to the session's trials checked before it when it is the session's first.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from sqlalchemy.orm import Session

from app.audit import service as audit
from app.errors import Conflict, Invalid, NotFound, Unavailable
from app.experiments import service as experiments
from app.sessions import fidelity
from app.sessions import repository as repo
from app.sessions import service as sessions
from app.sessions.models import ForceCalibration
from app.sessions.rig import RigConfig
from app.subjects import service as subjects
from sim_backend.force_calibration import CalibrationError, ForceCalibrationResult, calibrate_force
from sim_backend.rig import RigError
from sim_backend.rig_factory import make_rig

#: Pause between readings on a paced rig: the loop's 1 kHz (1 s of readings with the weight on).
READING_PERIOD_S = 0.001
#: A UDP rig's waits for a static reading's answer, and for any answer before it is lost, s.
CALIBRATION_READ_TIMEOUT_S = 0.02
CALIBRATION_LOST_AFTER_S = 1.0


@dataclass(frozen=True)
class CalibrationSetup:
    """The rig a session's calibration is taken on."""

    session_id: int
    rig_mode: str
    spec: dict[str, Any]


def session_of(db: Session, experiment_id: int, subject_code: str) -> int:
    """The id of the experiment's session of the subject with that code (404 if none)."""
    subject = subjects.get_by_code(db, subject_code)
    session = None if subject is None else repo.find_session(db, experiment_id, subject.id)
    if session is None:
        raise NotFound(f"no session of subject {subject_code!r} in experiment {experiment_id}")
    return session.id


def prepare(db: Session, session_id: int, config: RigConfig) -> CalibrationSetup:
    """The session's rig (404 for an unknown session; 409 while one of its trials runs).

    A session with a virtual operator runs on the instant simulation, as its trials do.
    """
    session = sessions.get_session(db, session_id)
    if any(t.state == "running" for t in repo.trials_of(db, session_id)):
        raise Conflict("a trial of this session is running on the rig: calibrate between trials")
    if session.operator == "virtual" or config.mode != "udp":
        mode = "sim" if session.operator == "virtual" else config.mode
        return CalibrationSetup(session_id, mode, {"kind": "sim", "subject_seed": 0})
    experiment = experiments.get_experiment(db, session.experiment_id)
    spec = {"kind": "udp", "host": config.host, "port": config.port, "profile": experiment.rig_profile or {}}
    # a static reading has no deadline: wait for each answer longer than a trial's step
    spec.update(read_timeout_s=CALIBRATION_READ_TIMEOUT_S, lost_after_s=CALIBRATION_LOST_AFTER_S)
    return CalibrationSetup(session_id, "udp", spec)


def measure(setup: CalibrationSetup, reference_mass_kg: float) -> ForceCalibrationResult:
    """Take the readings on the rig (no database): the weight on, then lifted off.

    422 for a reference mass out of range, 409 when the readings cannot be taken (the
    weight was not lifted off), 503 when the rig does not answer.
    """
    rig = make_rig(setup.spec)
    try:
        rig.open()
        period = READING_PERIOD_S if setup.rig_mode != "sim" else 0.0
        return calibrate_force(rig, reference_mass_kg, period_s=period)
    except ValueError as exc:
        field, _, rule = str(exc).partition(": ")
        raise Invalid(field, rule) from None
    except CalibrationError as exc:
        raise Conflict(f"force calibration: {exc}") from None
    except (RigError, OSError) as exc:
        raise Unavailable(f"rig: {exc}") from None
    finally:
        rig.close()


def record(db: Session, setup: CalibrationSetup, result: ForceCalibrationResult, *, actor: str) -> ForceCalibration:
    """Store the calibration (audited ``session.force_calibration``).

    The session's first calibration also holds for its trials checked before it (the
    gain is the sensor's): their records get its gain, and are flagged if it is off.
    """
    session = sessions.get_session(db, setup.session_id, for_update=True)
    first = not repo.force_calibrations(db, session.id)
    calibration = repo.add_force_calibration(
        db,
        ForceCalibration(
            session_id=session.id,
            rig_mode=setup.rig_mode,
            created_by=actor,
            **result.to_dict(),
        ),
    )
    updated: list[int] = []
    if first:
        limit = force_gain_limit(db, session.experiment_id)
        snapshot = fidelity.CalibrationSnapshot.of(calibration)
        for trial in repo.checked_trials_of(db, session.id):
            trial.fidelity = fidelity.with_force_gain(trial.fidelity, snapshot, limit)
            updated.append(trial.id)
        db.flush()
    audit.record(
        db,
        actor=actor,
        action="session.force_calibration",
        entity="session",
        entity_id=session.id,
        after={**result.to_dict(), "id": calibration.id, "rig_mode": setup.rig_mode, "trials_updated": updated},
    )
    return calibration


def force_gain_limit(db: Session, experiment_id: int) -> float:
    """The protocol's limit on |gain − 1| (its fidelity section's ``force_gain_rel``)."""
    return experiments.protocol_of(db, experiment_id).fidelity.force_gain_rel


def calibrations(db: Session, session_id: int) -> list[ForceCalibration]:
    """The session's calibrations, oldest first (404 for an unknown session)."""
    sessions.get_session(db, session_id)
    return repo.force_calibrations(db, session_id)


def snapshots(db: Session, session_id: int) -> list[fidelity.CalibrationSnapshot]:
    """The session's calibrations as the fidelity check takes them, oldest first."""
    return [fidelity.CalibrationSnapshot.of(c) for c in repo.force_calibrations(db, session_id)]
