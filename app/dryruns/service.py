"""Dry runs: a sim_backend VirtualSubject pushes the simulated rig and answers the prompts.

Used by ``assistlab demo`` and by sessions created with ``operator: "virtual"``, so a lab
can see a protocol's data and analysis before the first participant.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from app.db import Database
from app.dryruns.schemas import DryRunSession, DryRunsPublic
from app.errors import Conflict, Invalid
from app.experiments.service import get_experiment
from app.protocols import AdaptiveStimulus, Protocol, next_prompt
from app.responses import adaptive, optimize
from app.responses import service as responses
from app.sessions import repository as repo
from app.sessions import rig
from app.sessions import service as sessions
from app.sessions.runner import run_trial_now
from app.sessions.schemas import SessionCreate
from app.subjects import service as subjects
from app.subjects.schemas import SubjectCreate
from sim_backend import AssistParams, SimResult, VirtualSubject

ACTOR = "virtual-subject"


def _result_of(trial) -> SimResult:
    signals = rig.decode_signals(trial.signals, trial.signals_encoding)
    return SimResult(**{name: signals[name].astype(np.float64) for name in rig.SIGNAL_NAMES})


def observer_of(subject: VirtualSubject, params: AssistParams, stimulus: AdaptiveStimulus, *, seed: int):
    """The virtual subject as a psychometric observer of one adaptive trial
    (`VirtualSubject.comparison_observer`: the power analysis simulates the same one)."""
    return subject.comparison_observer(params, rendered=stimulus.comparison == "rendered", seed=seed)


def virtual_answers(db: Session, protocol: Protocol, session, trial) -> list[dict[str, Any]]:
    """Answer every prompt of a trial as the session's virtual subject would.

    An adaptive trial's comparison is answered by `observer_of` the subject; an optimize
    trial is rated for the setting it ran (its stimulus' masses).
    """
    condition = rig.effective_condition(trial.condition, trial.stimulus)
    subject = VirtualSubject(rig.operator_seed(session.seed), box=rig.box(condition))
    params, law = rig.assist_params(protocol, condition), rig.mass_law(condition)
    result = _result_of(trial)
    rng = np.random.default_rng(trial.trial_seed)
    answers: list[dict[str, Any]] = []
    stimulus = trial.stimulus if protocol.instruments.adaptive_method is not None else None
    while (prompt := next_prompt(protocol, answers, trial_seed=trial.trial_seed, stimulus=stimulus)) is not None:
        if prompt.kind == "maneuverability":
            answers.append(
                {"kind": "maneuverability", "value": int(subject.rate_maneuverability(result, params, law, rng=rng))}
            )
        elif prompt.kind == "performance":
            value = subject.rate_performance(result, params, law, prompt.criterion, rng=rng)
            answers.append({"kind": "performance", "criterion": prompt.criterion, "value": int(value)})
        elif stimulus is not None:
            shown = AdaptiveStimulus.from_dict(stimulus)
            observer = observer_of(subject, params, shown, seed=trial.trial_seed)
            judgement = observer.answer(_Presented(shown.level_kg, shown.interval))
            if prompt.kind == "interval_judgement":
                answers.append({"kind": "interval_judgement", "heavier": judgement})
            else:
                answers.append({"kind": "weight_judgement", "reference_kg": shown.level_kg, "judgement": judgement})
        else:
            judgement = subject.judge_weight(
                params, prompt.reference_kg, rng=rng, allow_same=prompt.method != "constant_stimuli"
            )
            answers.append({"kind": "weight_judgement", "reference_kg": prompt.reference_kg, "judgement": judgement})
    return answers


@dataclass(frozen=True)
class _Presented:
    level: float
    interval: int | None


def dry_run_session(database: Database, session_id: int, *, max_reruns: int = 3) -> None:
    """Run and answer every remaining trial of a session; faulted trials are re-run."""
    reruns = 0
    while True:
        with database.unit_of_work(write=False) as db:
            # An optimize trial's model fit, outside the write turn (`optimize.warm`).
            session = sessions.get_session(db, session_id)
            trial = sessions.current_trial(db, session)
            if trial is not None:
                optimize.warm(db, sessions.protocol_of_session(db, session), session, trial)
        with database.unit_of_work(write=True) as db:
            session = sessions.get_session(db, session_id)
            trial = sessions.current_trial(db, session)
            if trial is None:
                return
            if trial.state == "faulted":
                if reruns >= max_reruns:
                    raise RuntimeError(f"trial {trial.id} keeps faulting: {trial.fault_reason}")
                reruns += 1
                adaptive.rerun_trial(db, trial.id, actor=ACTOR, reason="dry run: automatic re-run")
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


def create_dry_runs(db: Session, experiment_id: int, subjects: int, *, actor: str) -> list:
    """``subjects`` new virtual subjects, each with a session (`create_dry_run_session`).

    The caller starts each session's dry run (`dry_run_session`) once this has committed.
    """
    return [create_dry_run_session(db, experiment_id, actor=actor) for _ in range(subjects)]


def poll_url(experiment_id: int, session_ids: list[int]) -> str:
    return f"/api/v1/experiments/{experiment_id}/dry-runs?sessions={','.join(str(i) for i in session_ids)}"


def dry_run_progress(db: Session, experiment_id: int, session_ids: list[int] | None) -> DryRunsPublic:
    """How far the experiment's virtual sessions are (those of ``session_ids``, or all).

    An id that is not a virtual session of this experiment is a 422 naming it.
    """
    get_experiment(db, experiment_id)
    virtual = [s for s in repo.list_sessions(db, experiment_id) if s.operator == "virtual"]
    if session_ids is not None:
        by_id = {s.id: s for s in virtual}
        unknown = [i for i in session_ids if i not in by_id]
        if unknown:
            raise Invalid("sessions", f"must list dry-run sessions of experiment {experiment_id} (not {unknown[0]})")
        virtual = [by_id[i] for i in session_ids]
    counts = repo.complete_counts(db, [s.id for s in virtual])
    codes = {s.id: subjects.get_subject(db, s.subject_id).code for s in virtual}
    rows = [
        DryRunSession(
            id=s.id,
            subject_code=codes[s.id],
            status=s.status,
            slots_complete=counts.get(s.id, 0),
            n_slots=len(s.schedule["slots"]),
        )
        for s in virtual
    ]
    done = sum(1 for r in rows if r.status in ("complete", "abandoned"))
    return DryRunsPublic(
        experiment_id=experiment_id,
        sessions=rows,
        done=done,
        total=len(rows),
        complete=done == len(rows),
        poll=poll_url(experiment_id, [r.id for r in rows]),
    )
