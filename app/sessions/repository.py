"""Queries of sessions and trials."""

from __future__ import annotations

from typing import Any

from sqlalchemy import Text, bindparam, cast, delete, func, insert, or_, select, update
from sqlalchemy.orm import Session, defer, undefer

from app.sessions.models import LOST_RUN_FAULT, METRIC_COLUMNS, ExperimentSession, ForceCalibration, Trial
from app.subjects.models import Subject

# The statements of every answer, built once: constructing a select() costs more than
# SQLAlchemy's compiled-statement cache saves (measured: a trial by id, 370 -> 220 us).
_SESSION_BY_ID = select(ExperimentSession).where(ExperimentSession.id == bindparam("id"))
_SESSION_BY_ID_FOR_UPDATE = _SESSION_BY_ID.with_for_update()
_TRIAL_BY_ID = select(Trial).where(Trial.id == bindparam("id"))
_TRIAL_BY_ID_FOR_UPDATE = _TRIAL_BY_ID.with_for_update()
# An answer's lock on its trial: the JSON records it does not read stay in the row (loaded
# if accessed), as decoding them cost a measurable share of the write turn.
_TRIAL_TO_CHECK = _TRIAL_BY_ID.options(defer(Trial.provenance), defer(Trial.fidelity))
_TRIAL_TO_ANSWER = _TRIAL_TO_CHECK.with_for_update()


def get_session(db: Session, session_id: int, *, for_update: bool = False) -> ExperimentSession | None:
    return db.scalars(_SESSION_BY_ID_FOR_UPDATE if for_update else _SESSION_BY_ID, {"id": session_id}).first()


def find_session(db: Session, experiment_id: int, subject_id: int) -> ExperimentSession | None:
    return db.scalars(
        select(ExperimentSession).where(
            ExperimentSession.experiment_id == experiment_id, ExperimentSession.subject_id == subject_id
        )
    ).first()


def count_sessions(db: Session, experiment_id: int) -> int:
    return db.scalar(select(func.count()).where(ExperimentSession.experiment_id == experiment_id)) or 0


def held_rows(db: Session, experiment_id: int) -> list[tuple[int, str]]:
    """(row, status) of the experiment's sessions that hold a counterbalancing row."""
    rows = db.execute(
        select(ExperimentSession.allocation_row, ExperimentSession.status).where(
            ExperimentSession.experiment_id == experiment_id, ExperimentSession.allocation_row.is_not(None)
        )
    )
    return [(row, status) for row, status in rows]


def is_virtual_subject(db: Session, subject_id: int) -> bool:
    """Whether the subject has run as a virtual operator (a dry run's subject)."""
    stmt = select(ExperimentSession.id).where(
        ExperimentSession.subject_id == subject_id, ExperimentSession.operator == "virtual"
    )
    return db.scalar(stmt.limit(1)) is not None


def virtual_subject_ids(db: Session) -> set[int]:
    """Subjects who have run as a virtual operator."""
    return set(db.scalars(select(ExperimentSession.subject_id).where(ExperimentSession.operator == "virtual")))


def list_sessions(db: Session, experiment_id: int) -> list[ExperimentSession]:
    return list(
        db.scalars(
            select(ExperimentSession)
            .where(ExperimentSession.experiment_id == experiment_id)
            .order_by(ExperimentSession.subject_index)
        )
    )


def get_trial(db: Session, trial_id: int, *, for_update: bool = False) -> Trial | None:
    return db.scalars(_TRIAL_BY_ID_FOR_UPDATE if for_update else _TRIAL_BY_ID, {"id": trial_id}).first()


def trial_to_answer(db: Session, trial_id: int, *, for_update: bool = True) -> Trial | None:
    """The trial, locked for an answer (`app.responses.service.submit_answer`), or
    unlocked for the check ahead of it (`prepare_answer`)."""
    return db.scalars(_TRIAL_TO_ANSWER if for_update else _TRIAL_TO_CHECK, {"id": trial_id}).first()


def lock_trials(db: Session, trial_ids: list[int]) -> list[Trial]:
    """The trials, locked for update in id order (so two lockers never wait on each other
    in a cycle), with their columns re-read once the locks are held."""
    if not trial_ids:
        return []
    stmt = (
        select(Trial)
        .where(Trial.id.in_(sorted(trial_ids)))
        .order_by(Trial.id)
        .with_for_update()
        .execution_options(populate_existing=True)
    )
    return list(db.scalars(stmt))


def trials_of(db: Session, session_id: int) -> list[Trial]:
    return list(db.scalars(select(Trial).where(Trial.session_id == session_id).order_by(Trial.slot, Trial.attempt)))


def latest_attempt(db: Session, session_id: int, slot: int) -> Trial | None:
    return db.scalars(
        select(Trial).where(Trial.session_id == session_id, Trial.slot == slot).order_by(Trial.attempt.desc()).limit(1)
    ).first()


def pending_of_condition(db: Session, session_id: int, condition_key: str, *, after_slot: int) -> list[Trial]:
    """The condition's pending trials in slots after ``after_slot``, in slot order."""
    return list(
        db.scalars(
            select(Trial)
            .where(
                Trial.session_id == session_id,
                Trial.condition_key == condition_key,
                Trial.slot > after_slot,
                Trial.state == "pending",
            )
            .order_by(Trial.slot)
        )
    )


def skipped_of_condition(db: Session, session_id: int, condition_key: str, *, after_slot: int) -> list[Trial]:
    """The condition's skipped trials in slots after ``after_slot``, in slot order."""
    return list(
        db.scalars(
            select(Trial)
            .where(
                Trial.session_id == session_id,
                Trial.condition_key == condition_key,
                Trial.slot > after_slot,
                Trial.state == "skipped",
            )
            .order_by(Trial.slot)
        )
    )


def latest_not_skipped_before(db: Session, session_id: int, slot: int) -> Trial | None:
    """The latest attempt of the last slot before ``slot`` that was not skipped (a skipped
    slot has one attempt: only a never-run slot is skipped)."""
    stmt = (
        select(Trial)
        .where(Trial.session_id == session_id, Trial.slot < slot, Trial.state != "skipped")
        .order_by(Trial.slot.desc(), Trial.attempt.desc())
        .limit(1)
    )
    return db.scalars(stmt).first()


def completed_of_condition(db: Session, session_id: int, condition_key: str, *, before_slot: int) -> list[Trial]:
    """The condition's completed, not superseded trials in slots before ``before_slot``, in slot order."""
    return list(
        db.scalars(
            select(Trial)
            .options(defer(Trial.provenance))
            .where(
                Trial.session_id == session_id,
                Trial.condition_key == condition_key,
                Trial.slot < before_slot,
                Trial.state == "complete",
                Trial.superseded.is_(False),
            )
            .order_by(Trial.slot)
        )
    )


def faulted_of_condition(db: Session, session_id: int, condition_key: str, *, up_to_slot: int) -> list[Trial]:
    """The condition's trials that the rig faulted (not lost runs) in slots up to ``up_to_slot``, in slot order."""
    return list(
        db.scalars(
            select(Trial)
            .options(defer(Trial.provenance))
            .where(
                Trial.session_id == session_id,
                Trial.condition_key == condition_key,
                Trial.slot <= up_to_slot,
                Trial.state == "faulted",
                or_(Trial.fault_reason.is_(None), Trial.fault_reason != LOST_RUN_FAULT),
            )
            .order_by(Trial.slot, Trial.attempt)
        )
    )


def run_after(db: Session, session_id: int, slot: int) -> bool:
    """Whether some attempt of a slot after ``slot`` has been run (is neither pending nor skipped)."""
    stmt = select(Trial.id).where(
        Trial.session_id == session_id, Trial.slot > slot, Trial.state.not_in(("pending", "skipped"))
    )
    return db.scalar(stmt.limit(1)) is not None


def running_trials(db: Session) -> list[Trial]:
    return list(db.scalars(select(Trial).where(Trial.state == "running")))


def complete_counts(db: Session, session_ids: list[int]) -> dict[int, int]:
    """Completed (not superseded) trials per session."""
    if not session_ids:
        return {}
    rows = db.execute(
        select(Trial.session_id, func.count())
        .where(Trial.session_id.in_(session_ids), Trial.state == "complete", Trial.superseded.is_(False))
        .group_by(Trial.session_id)
    )
    return {sid: n for sid, n in rows}


def completion_times(db: Session, session_id: int) -> list:
    """When each completed trial of the session was completed, oldest first."""
    return list(
        db.scalars(
            select(Trial.completed_at)
            .where(Trial.session_id == session_id, Trial.state == "complete", Trial.completed_at.is_not(None))
            .order_by(Trial.completed_at)
        )
    )


def trial_signals(db: Session, trial_id: int) -> tuple[bytes | None, str | None]:
    row = db.execute(select(Trial.signals, Trial.signals_encoding).where(Trial.id == trial_id)).first()
    return (row[0], row[1]) if row else (None, None)


_SUMMARY_COLUMNS = (
    "id",
    "session_id",
    "slot",
    "attempt",
    "state",
    "superseded",
    "condition_key",
    "repetition",
    "fault_reason",
    "started_at",
    "ended_at",
    "completed_at",
    "n_samples",
    "stimulus",
    "fidelity",
    *METRIC_COLUMNS,
)


def trial_summaries(db: Session, session_id: int) -> list[Any]:
    """Every attempt of a session as read-only rows (attribute access like a Trial, but
    no ORM identity or change tracking: several times cheaper for the 100+ attempts the
    session JSON lists every dashboard poll), in slot and attempt order.

    The condition comes as its JSON text (``condition_json``): a session's 100+ attempts
    share a dozen conditions, so the caller decodes each distinct text once.
    """
    table = Trial.__table__
    columns = [*(table.c[name] for name in _SUMMARY_COLUMNS), cast(table.c.condition, Text).label("condition_json")]
    return list(
        db.execute(select(*columns).where(table.c.session_id == session_id).order_by(table.c.slot, table.c.attempt))
    )


def attempts_of(db: Session, session_id: int) -> list[Trial]:
    """Every attempt of a session for display: without provenance and condition (the list
    shows the condition's key; decoding 100+ JSON conditions was a tenth of the runner
    page), nor signals, deferred anyway. A deferred column loads when it is used."""
    return list(db.scalars(_ATTEMPTS_OF, {"session_id": session_id}))


_ATTEMPTS_OF = (
    select(Trial)
    .options(defer(Trial.provenance), defer(Trial.condition))
    .where(Trial.session_id == bindparam("session_id"))
    .order_by(Trial.slot, Trial.attempt)
)


def fidelity_rows(db: Session, experiment_id: int, *, include_pilots: bool = True, analysed_only: bool = False):
    """The experiment's attempts with stored samples (those the fidelity check can see) as plain
    rows (trial_id, session_id, subject_code, pilot, slot, attempt, state, superseded,
    condition_key, fidelity), in session and slot order.

    ``analysed_only``: the complete, non-superseded attempts (what the analysis uses).
    """
    stmt = (
        select(
            Trial.id.label("trial_id"),
            Trial.session_id,
            Subject.code.label("subject_code"),
            ExperimentSession.pilot,
            Trial.slot,
            Trial.attempt,
            Trial.state,
            Trial.superseded,
            Trial.condition_key,
            Trial.fidelity,
        )
        .join(ExperimentSession, ExperimentSession.id == Trial.session_id)
        .join(Subject, Subject.id == ExperimentSession.subject_id)
        .where(ExperimentSession.experiment_id == experiment_id, Trial.signals.is_not(None))
    )
    if not include_pilots:
        stmt = stmt.where(ExperimentSession.pilot.is_(False))
    if analysed_only:
        stmt = stmt.where(Trial.state == "complete", Trial.superseded.is_(False))
    return db.execute(stmt.order_by(ExperimentSession.subject_index, Trial.session_id, Trial.slot, Trial.attempt)).all()


def trials_to_check(db: Session, experiment_id: int, *, everything: bool, after_id: int, limit: int) -> list[Trial]:
    """Up to ``limit`` trials of the experiment with stored samples, ids after ``after_id``
    in id order, samples loaded; only those without a fidelity record unless ``everything``."""
    stmt = (
        select(Trial)
        .options(undefer(Trial.signals))
        .join(ExperimentSession, ExperimentSession.id == Trial.session_id)
        .where(ExperimentSession.experiment_id == experiment_id, Trial.signals.is_not(None), Trial.id > after_id)
    )
    if not everything:  # none yet: SQL NULL, or a JSON null written by hand
        stmt = stmt.where(or_(Trial.fidelity.is_(None), cast(Trial.fidelity, Text) == "null"))
    return list(db.scalars(stmt.order_by(Trial.id).limit(limit)))


# --- force calibrations (app.sessions.calibration) -------------------------------------


def add_force_calibration(db: Session, calibration: ForceCalibration) -> ForceCalibration:
    db.add(calibration)
    db.flush()
    return calibration


def force_calibrations(db: Session, session_id: int) -> list[ForceCalibration]:
    """The session's force calibrations, oldest first."""
    stmt = select(ForceCalibration).where(ForceCalibration.session_id == session_id)
    return list(db.scalars(stmt.order_by(ForceCalibration.created_at, ForceCalibration.id)))


def experiment_force_calibrations(db: Session, experiment_id: int) -> list[ForceCalibration]:
    """Every force calibration of the experiment's sessions, oldest first."""
    stmt = (
        select(ForceCalibration)
        .join(ExperimentSession, ExperimentSession.id == ForceCalibration.session_id)
        .where(ExperimentSession.experiment_id == experiment_id)
    )
    return list(db.scalars(stmt.order_by(ForceCalibration.created_at, ForceCalibration.id)))


def checked_trials_of(db: Session, session_id: int) -> list[Trial]:
    """The session's trials with a fidelity record, in id order (their samples not loaded)."""
    stmt = select(Trial).where(Trial.session_id == session_id, Trial.fidelity.is_not(None))
    return [t for t in db.scalars(stmt.order_by(Trial.id).with_for_update()) if t.fidelity]


# --- imported sessions (app.exports.importer through app.sessions.service) --------------


def insert_sessions(db: Session, rows: list[dict[str, Any]]) -> list[int]:
    """Insert session rows in one statement; their ids in the order given."""
    if not rows:
        return []
    stmt = insert(ExperimentSession).returning(ExperimentSession.id, sort_by_parameter_order=True)
    return list(db.scalars(stmt, rows))


def insert_trials(db: Session, rows: list[dict[str, Any]]) -> list[int]:
    """Insert trial rows in one statement; their ids in the order given."""
    if not rows:
        return []
    return list(db.scalars(insert(Trial).returning(Trial.id, sort_by_parameter_order=True), rows))


def subjects_with_session(db: Session, experiment_id: int, subject_ids: list[int]) -> list[int]:
    """Which of these subjects already have a session in the experiment."""
    if not subject_ids:
        return []
    return list(
        db.scalars(
            select(ExperimentSession.subject_id).where(
                ExperimentSession.experiment_id == experiment_id, ExperimentSession.subject_id.in_(subject_ids)
            )
        )
    )


def session_subject_ids(db: Session, experiment_id: int) -> list[int]:
    return list(
        db.scalars(select(ExperimentSession.subject_id).where(ExperimentSession.experiment_id == experiment_id))
    )


def move_sessions(db: Session, from_experiment_id: int, to_experiment_id: int, *, index_offset: int) -> int:
    """Re-point every session of one experiment to another, shifting their enrolment indexes."""
    result = db.execute(
        update(ExperimentSession)
        .where(ExperimentSession.experiment_id == from_experiment_id)
        .values(experiment_id=to_experiment_id, subject_index=ExperimentSession.subject_index + index_offset)
        .execution_options(synchronize_session=False)
    )
    return result.rowcount or 0


def delete_some_sessions(db: Session, experiment_id: int, limit: int) -> int:
    """Delete up to ``limit`` sessions of the experiment (their trials and answers cascade)."""
    ids = list(
        db.scalars(select(ExperimentSession.id).where(ExperimentSession.experiment_id == experiment_id).limit(limit))
    )
    if ids:
        db.execute(
            delete(ExperimentSession).where(ExperimentSession.id.in_(ids)).execution_options(synchronize_session=False)
        )
    return len(ids)


def subjects_in_any_session(db: Session, subject_ids: list[int]) -> set[int]:
    if not subject_ids:
        return set()
    return set(db.scalars(select(ExperimentSession.subject_id).where(ExperimentSession.subject_id.in_(subject_ids))))
