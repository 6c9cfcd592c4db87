"""Dry runs: a sim_backend VirtualSubject pushes the simulated rig and answers the prompts.

Used by ``assistlab demo`` and by sessions created with ``operator: "virtual"``, so a lab
can see a protocol's data and analysis before the first participant.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from app.db import Database
from app.errors import Conflict
from app.experiments.service import get_experiment
from app.protocols import Protocol, next_prompt
from app.responses import adaptive
from app.responses import service as responses
from app.sessions import repository as repo
from app.sessions import rig
from app.sessions import service as sessions
from app.sessions.runner import run_trial_now
from app.sessions.schemas import SessionCreate
from app.subjects import service as subjects
from app.subjects.schemas import SubjectCreate
from sim_backend import SimResult, VirtualSubject

ACTOR = "virtual-subject"


def _result_of(trial) -> SimResult:
    signals = rig.decode_signals(trial.signals, trial.signals_encoding)
    return SimResult(**{name: signals[name].astype(np.float64) for name in rig.SIGNAL_NAMES})


def virtual_answers(db: Session, protocol: Protocol, session, trial) -> list[dict[str, Any]]:
    """Answer every prompt of a trial as the session's virtual subject would."""
    subject = VirtualSubject(rig.operator_seed(session.seed), box=rig.box(trial.condition))
    params, law = rig.assist_params(protocol, trial.condition), rig.mass_law(trial.condition)
    result = _result_of(trial)
    rng = np.random.default_rng(trial.trial_seed)
    answers: list[dict[str, Any]] = []
    while (prompt := next_prompt(protocol, answers, trial_seed=trial.trial_seed)) is not None:
        if prompt.kind == "maneuverability":
            answers.append(
                {"kind": "maneuverability", "value": int(subject.rate_maneuverability(result, params, law, rng=rng))}
            )
        elif prompt.kind == "performance":
            value = subject.rate_performance(result, params, law, prompt.criterion, rng=rng)
            answers.append({"kind": "performance", "criterion": prompt.criterion, "value": int(value)})
        else:
            judgement = subject.judge_weight(
                params, prompt.reference_kg, rng=rng, allow_same=prompt.method != "constant_stimuli"
            )
            answers.append({"kind": "weight_judgement", "reference_kg": prompt.reference_kg, "judgement": judgement})
    return answers


def dry_run_session(database: Database, session_id: int, *, max_reruns: int = 3) -> None:
    """Run and answer every remaining trial of a session; faulted trials are re-run."""
    reruns = 0
    while True:
        with database.unit_of_work(write=True) as db:
            session = sessions.get_session(db, session_id)
            trial = sessions.current_trial(db, session)
            if trial is None:
                return
            if trial.state == "faulted":
                if reruns >= max_reruns:
                    raise RuntimeError(f"trial {trial.id} keeps faulting: {trial.fault_reason}")
                reruns += 1
                sessions.rerun_trial(db, trial.id, actor=ACTOR, reason="dry run: automatic re-run")
                continue
            trial_id = trial.id
            if trial.state == "pending":
                adaptive.begin_run(db, trial_id, actor=ACTOR)
            state = trial.state
        if state in ("pending", "running"):
            run_trial_now(database, trial_id)
        with database.unit_of_work(write=True) as db:
            trial = sessions.get_trial(db, trial_id)
            if trial.state != "awaiting_responses":
                continue
            session = sessions.get_session(db, trial.session_id)
            protocol = sessions.protocol_of_session(db, session)
            already = len(responses.open_responses(db, trial.id))
            for n, answer in enumerate(virtual_answers(db, protocol, session, trial)):
                if n < already:
                    continue
                responses.submit_answer(db, trial.id, answer, key=f"virtual-{trial.id}-{n}", actor=ACTOR)


def create_dry_run_session(db: Session, experiment_id: int, *, actor: str):
    """A new virtual subject (code ``V<experiment>-<n>``) and its session with a virtual operator.

    The caller starts the dry run (`dry_run_session`) once this has committed.
    """

    experiment = get_experiment(db, experiment_id)
    n = repo.count_sessions(db, experiment.id) + 1
    while subjects.get_by_code(db, code := f"V{experiment.id}-{n:02d}") is not None:
        n += 1
    subject = subjects.create_subject(db, SubjectCreate(code=code, notes="virtual subject for a dry run"), actor=actor)
    return sessions.create_session(
        db, experiment.id, SessionCreate(subject_id=subject.id, operator="virtual"), actor=actor
    )


def check_dry_runnable(db: Session, session_id: int):
    """Only an open session with a virtual operator is dry-run (409 otherwise)."""

    session = sessions.get_session(db, session_id)
    if session.operator != "virtual":
        raise Conflict(f"session {session.id} has a person as operator; only virtual sessions are dry-run")
    if session.status in ("complete", "abandoned", "paused"):
        raise Conflict(f"session {session.id} is {session.status}")
    return session
