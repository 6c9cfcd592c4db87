"""Queries of the exports and the analysis: an experiment's sessions, trials and responses."""

from __future__ import annotations

from collections.abc import Sequence

from sqlalchemy import or_, select
from sqlalchemy.orm import Session, undefer

from app.experiments.models import Experiment
from app.exports.models import ImportStaging
from app.responses.models import Response
from app.sessions.models import LOST_RUN_FAULT, METRIC_COLUMNS, ExperimentSession, Trial
from app.subjects.models import Subject


def get_by_name(db: Session, name: str) -> Experiment | None:
    return db.scalars(select(Experiment).where(Experiment.name == name)).first()


def sessions_with_subjects(
    db: Session, experiment_id: int, *, include_pilots: bool = True
) -> list[tuple[ExperimentSession, Subject]]:
    """The experiment's sessions in enrolment order, each with its subject (pilots too, unless not asked)."""
    stmt = (
        select(ExperimentSession, Subject)
        .join(Subject, Subject.id == ExperimentSession.subject_id)
        .where(ExperimentSession.experiment_id == experiment_id)
    )
    if not include_pilots:
        stmt = stmt.where(ExperimentSession.pilot.is_(False))
    rows = db.execute(stmt.order_by(ExperimentSession.subject_index, ExperimentSession.id)).all()
    return [(s, subj) for s, subj in rows]


def trials_of_sessions(
    db: Session, session_ids: Sequence[int], *, analysed_only: bool, with_signals: bool = False
) -> list[Trial]:
    """Trials of these sessions in (session, slot, attempt) order.

    ``analysed_only``: the complete, non-superseded attempts (what the analysis uses).
    """
    if not session_ids:
        return []
    stmt = select(Trial).where(Trial.session_id.in_(list(session_ids)))
    if analysed_only:
        stmt = stmt.where(Trial.state == "complete", Trial.superseded.is_(False))
    if with_signals:
        stmt = stmt.options(undefer(Trial.signals))
    return list(db.scalars(stmt.order_by(Trial.session_id, Trial.slot, Trial.attempt)))


def rig_faulted_stimuli(db: Session, session_ids: Sequence[int]) -> list[tuple[int, dict]]:
    """(session id, stimulus) of the attempts the rig faulted (not runs lost with their
    process), in slot and attempt order: an optimize search's replay keeps away from
    their settings, as the session's did."""
    if not session_ids:
        return []
    rows = db.execute(
        select(Trial.session_id, Trial.stimulus)
        .where(
            Trial.session_id.in_(list(session_ids)),
            Trial.state == "faulted",
            Trial.stimulus.is_not(None),
            or_(Trial.fault_reason.is_(None), Trial.fault_reason != LOST_RUN_FAULT),
        )
        .order_by(Trial.session_id, Trial.slot, Trial.attempt)
    )
    return [(session_id, stimulus) for session_id, stimulus in rows if stimulus is not None]


def analysed_trial_rows(db: Session, session_ids: Sequence[int]):
    """The analysed attempts as plain rows (id, session_id, slot, attempt, condition_key, stimulus,
    fidelity, metrics).

    Rows, not ORM objects: the exports read many thousands of them and never change one.
    """
    if not session_ids:
        return []
    return db.execute(
        select(
            Trial.id,
            Trial.session_id,
            Trial.slot,
            Trial.attempt,
            Trial.condition_key,
            Trial.stimulus,
            Trial.fidelity,
            *(getattr(Trial, m) for m in METRIC_COLUMNS),
        )
        .where(Trial.session_id.in_(list(session_ids)), Trial.state == "complete", Trial.superseded.is_(False))
        .order_by(Trial.session_id, Trial.slot, Trial.attempt)
    ).all()


def trial_condition(db: Session, trial_id: int) -> dict:
    return db.scalar(select(Trial.condition).where(Trial.id == trial_id))


def response_rows(db: Session, trial_ids: Sequence[int]):
    """The trials' live responses as plain rows (trial_id, kind, criterion, value, reference_kg, judgement)."""
    if not trial_ids:
        return []
    return db.execute(
        select(
            Response.trial_id,
            Response.kind,
            Response.criterion,
            Response.value,
            Response.reference_kg,
            Response.judgement,
        )
        .where(Response.trial_id.in_(list(trial_ids)), Response.retracted_at.is_(None))
        .order_by(Response.trial_id, Response.id)
    ).all()


def responses_of_trials(db: Session, trial_ids: Sequence[int], *, include_retracted: bool = False) -> list[Response]:
    """Responses of these trials in the order they were given."""
    if not trial_ids:
        return []
    stmt = select(Response).where(Response.trial_id.in_(list(trial_ids)))
    if not include_retracted:
        stmt = stmt.where(Response.retracted_at.is_(None))
    return list(db.scalars(stmt.order_by(Response.trial_id, Response.id)))


def signal_blob(db: Session, trial_id: int) -> tuple[bytes | None, str | None]:
    row = db.execute(select(Trial.signals, Trial.signals_encoding).where(Trial.id == trial_id)).first()
    return (row[0], row[1]) if row else (None, None)


def trial_ids_with_signals(db: Session, session_ids: Sequence[int]) -> list[tuple[int, int, int, int, str, bool]]:
    """(trial id, session id, slot, attempt, state, superseded) of every attempt with stored signals."""
    if not session_ids:
        return []
    rows = db.execute(
        select(Trial.id, Trial.session_id, Trial.slot, Trial.attempt, Trial.state, Trial.superseded)
        .where(Trial.session_id.in_(list(session_ids)), Trial.signals.is_not(None))
        .order_by(Trial.session_id, Trial.slot, Trial.attempt)
    ).all()
    return [tuple(r) for r in rows]


# --- imports under way (app.exports.importer) -------------------------------------------


def staged_imports(db: Session) -> list[ImportStaging]:
    return list(db.scalars(select(ImportStaging).order_by(ImportStaging.id)))


def get_staged_import(db: Session, staging_id: int) -> ImportStaging | None:
    return db.get(ImportStaging, staging_id)
