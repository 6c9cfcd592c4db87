"""Adaptive trials: each trial's stimulus from its condition's stored answers, the end of a run, its re-run.

The procedure of a condition is a pure function of the protocol, the session seed and
the judgements of the condition's earlier completed trials (`app.protocols.adaptive_run`),
so nothing of it is kept but the answers and, on each trial, the stimulus it presented.
"""

from __future__ import annotations

from sqlalchemy.orm import Session

from app.errors import Conflict
from app.protocols import AdaptiveRun, Protocol, adaptive_run
from app.responses import optimize
from app.responses import repository as repo
from app.responses.models import answer_dict
from app.sessions import repository as session_repo
from app.sessions import service as sessions
from app.sessions.models import ExperimentSession, Trial


def condition_run(
    db: Session, protocol: Protocol, session: ExperimentSession, condition_key: str, before_slot: int
) -> AdaptiveRun:
    """The condition's run replayed from its completed trials in slots before ``before_slot``."""
    done = session_repo.completed_of_condition(db, session.id, condition_key, before_slot=before_slot)
    answers = repo.responses_of_trials(db, [t.id for t in done])
    return adaptive_run(
        protocol,
        condition_key,
        session_seed=session.seed,
        trials=[[answer_dict(r) for r in answers[t.id]] for t in done],
    )


def prepare_run(db: Session, trial_id: int) -> None:
    """In a read before the write turn that starts a trial: the work `begin_run` would do
    under the writers' lock that a read can do, so the lock is held briefly. An optimize
    trial's model fit (`app.responses.optimize.warm`) is remembered by its input and found
    again by `begin_run`; other trials need nothing."""
    trial = sessions.get_trial(db, trial_id)
    session = sessions.get_session(db, trial.session_id)
    optimize.warm(db, sessions.protocol_of_session(db, session), session, trial)


def begin_run(db: Session, trial_id: int, *, actor: str) -> Trial:
    """pending → running, with the stimulus of an adaptive protocol's trial worked out and stored.

    Every trial starts here (`app.sessions.service.begin_run` does the rest): for an
    adaptive protocol the condition's run is replayed from its completed trials and the
    trial stores ``run.next``; an optimize protocol's trial stores its setting
    (`app.responses.optimize.stimulus_of`). A condition whose run has finished has no pending slot
    left (`close_finished_run` skipped them when its last trial completed), so a finished
    run here is a 409, not a silent skip.
    """
    trial = sessions.get_trial(db, trial_id, for_update=True)
    session = sessions.get_session(db, trial.session_id, for_update=True)
    protocol = sessions.protocol_of_session(db, session)
    stimulus = None
    if protocol.optimize is not None and trial.state == "pending":
        stimulus = optimize.stimulus_of(db, protocol, session, trial)
    elif protocol.instruments.adaptive_method is not None and trial.state == "pending":
        run = condition_run(db, protocol, session, trial.condition_key, trial.slot)
        if run.next is None:
            raise Conflict(f"trial {trial.id} cannot be run: its condition's adaptive run has finished")
        stimulus = run.next.to_dict()
    return sessions.begin_run(db, trial_id, actor=actor, stimulus=stimulus)


def close_finished_run(db: Session, protocol: Protocol, session: ExperimentSession, trial: Trial, *, actor: str) -> int:
    """After an adaptive trial completes: if its condition's run has finished, skip the
    condition's remaining slots (pending → skipped); returns how many."""
    if protocol.instruments.adaptive_method is None:
        return 0
    run = condition_run(db, protocol, session, trial.condition_key, trial.slot + 1)
    if not run.finished:
        return 0
    return sessions.skip_rest_of_condition(db, session, trial.condition_key, after_slot=trial.slot, actor=actor)


def rerun_trial(db: Session, trial_id: int, *, actor: str, reason: str = "") -> Trial:
    """`app.sessions.service.rerun_trial`, and for the trial that finished its condition's
    adaptive run, the run reopened: the slots its finish skipped are pending again.

    The re-run trial is superseded, so the replay without it (the run as it was before
    that trial) is not finished and its next level is the one that trial presented: the
    new attempt presents it again. (Were the replay still finished, its slots stay skipped.)
    """
    trial = sessions.get_trial(db, trial_id, for_update=True)
    was_complete = trial.state == "complete"
    new = sessions.rerun_trial(db, trial_id, actor=actor, reason=reason)
    if was_complete:
        session = sessions.get_session(db, trial.session_id, for_update=True)
        protocol = sessions.protocol_of_session(db, session)
        if protocol.instruments.adaptive_method is not None:
            run = condition_run(db, protocol, session, trial.condition_key, trial.slot)
            if not run.finished:
                sessions.unskip_rest_of_condition(db, session, trial.condition_key, after_slot=trial.slot, actor=actor)
    return new
