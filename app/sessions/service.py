"""Rules of sessions and trials: schedules fixed at creation, the trial lifecycle, reruns.

Session states: scheduled → running ↔ paused → complete, or → abandoned from any open state.
Trial states: pending → running → awaiting_responses → complete, or running → faulted;
a faulted or spoiled trial (or the latest completed one, with a reason) is re-run as a
new attempt and the old one is kept, marked superseded (its state ``superseded`` if it
was still awaiting responses). An adaptive condition whose run has finished leaves its
remaining slots pending → skipped (never run), and back to pending if the trial that
finished it is re-run (`app.responses.adaptive.rerun_trial`). The session's ``current_slot`` points at
the slot being worked on; it passes over skipped slots. Sessions hold a counterbalancing
row as ``app.sessions.allocation`` says.
"""

from __future__ import annotations

import datetime as dt
import json
from dataclasses import dataclass
from typing import Any

from sqlalchemy.orm import Session

from app.audit import service as audit
from app.config import get_settings
from app.db import utcnow
from app.errors import Conflict, Invalid, NotFound
from app.experiments import service as experiments
from app.protocols import (
    Protocol,
    Schedule,
    build_schedule,
    derive_session_seed,
    derive_trial_seed,
    schedule_sha256,
    trial_complete,
)
from app.sessions import allocation, spool
from app.sessions import repository as repo
from app.sessions.models import LOST_RUN_FAULT, METRIC_COLUMNS, ExperimentSession, Trial
from app.sessions.schemas import Metrics, ResponsePublic, SessionCreate, SessionPublic, TrialPublic
from app.subjects import service as subjects


# A run not finished this long after its planned end is taken as lost (server restart,
# rig process killed) and faulted, so the trial can be re-run. Settings:
# ASSISTLAB_STALE_RUN_GRACE_S.
def _stale_run_grace_s() -> float:

    return get_settings().stale_run_grace_s


def protocol_of_session(db: Session, session: ExperimentSession) -> Protocol:
    return experiments.protocol_of(db, session.experiment_id)


def get_session(db: Session, session_id: int, *, for_update: bool = False) -> ExperimentSession:
    session = repo.get_session(db, session_id, for_update=for_update)
    if session is None:
        raise NotFound(f"session {session_id} not found")
    return session


def trial_to_answer(db: Session, trial_id: int, *, for_update: bool = True) -> Trial:
    """The trial, locked for storing an answer (or unlocked, to check one ahead); its
    provenance and fidelity records are loaded only if read."""
    trial = repo.trial_to_answer(db, trial_id, for_update=for_update)
    if trial is None:
        raise NotFound(f"trial {trial_id} not found")
    return trial


def get_trial(db: Session, trial_id: int, *, for_update: bool = False) -> Trial:
    trial = repo.get_trial(db, trial_id, for_update=for_update)
    if trial is None:
        raise NotFound(f"trial {trial_id} not found")
    return trial


@dataclass(frozen=True)
class PreparedSchedule:
    """A new session's schedule computed ahead of its write transaction (`prepare_schedule`)."""

    experiment_id: int
    subject_id: int
    protocol: dict[str, Any]
    subject_index: int
    square_index: int
    seed: int
    schedule: Schedule


def prepare_schedule(db: Session, experiment_id: int, subject_id: int | None) -> PreparedSchedule | None:
    """Compute the schedule the next session of ``subject_id`` would get, in a read transaction.

    Building a schedule is CPU work (seconds for thousands of trials with a run-length
    limit): a request does it here, before its write transaction, and `create_session`
    uses it if nothing it depends on changed meanwhile (else it builds it again). None
    when there is nothing to prepare (`create_session` then says what is wrong).
    """
    if subject_id is None:
        return None
    try:
        experiment = experiments.get_experiment(db, experiment_id)
        subject = subjects.get_subject(db, subject_id)
    except NotFound:
        return None
    protocol = Protocol.model_validate(experiment.protocol)
    subject_index = repo.count_sessions(db, experiment.id)
    square_index = _square_index(db, experiment.id, protocol, subject_index)
    seed = derive_session_seed(protocol.order.seed, subject.code, subject_index)
    schedule = build_schedule(protocol, seed, subject_index=square_index)
    return PreparedSchedule(
        experiment.id, subject.id, dict(experiment.protocol), subject_index, square_index, seed, schedule
    )


def _square_index(db: Session, experiment_id: int, protocol: Protocol, subject_index: int) -> int:
    """The Latin / Williams row the next session's schedule uses (`app.sessions.allocation`);
    without a square, the subject index."""
    rows = allocation.n_rows(protocol)
    if rows is None:
        return subject_index
    return allocation.next_row(rows, repo.held_rows(db, experiment_id))


def create_session(
    db: Session,
    experiment_id: int,
    data: SessionCreate,
    *,
    actor: str,
    prepared: PreparedSchedule | None = None,
) -> ExperimentSession:
    """Open a session: derive its seed, fix its schedule (hashed) and create its trials.

    ``prepared``: the schedule computed ahead by `prepare_schedule`, used when it still fits.
    """
    experiment = experiments.get_experiment(db, experiment_id, for_update=True)
    if experiment.status == "closed":
        raise Conflict(f"experiment {experiment.id} is closed")
    subject = subjects.get_subject(db, data.subject_id)
    if repo.find_session(db, experiment.id, subject.id) is not None:
        raise Conflict(f"subject {subject.code} already has a session in this experiment", field="subject_id")
    protocol = Protocol.model_validate(experiment.protocol)
    consent_waived = _check_consent(db, protocol, subject, data)
    subject_index = repo.count_sessions(db, experiment.id)
    seed = derive_session_seed(protocol.order.seed, subject.code, subject_index)
    # The square's row comes from the allocation over real subjects; a dry run or a
    # pilot rehearses the row the next real subject will get without taking it.
    square_index = _square_index(db, experiment.id, protocol, subject_index)
    allocation_row = None
    if allocation.n_rows(protocol) is not None and allocation.holds_row(data.operator, data.pilot):
        allocation_row = square_index
    if (
        prepared is not None
        and (prepared.experiment_id, prepared.subject_id, prepared.subject_index, prepared.square_index, prepared.seed)
        == (experiment.id, subject.id, subject_index, square_index, seed)
        and prepared.protocol == experiment.protocol
    ):
        schedule = prepared.schedule
    else:
        schedule = build_schedule(protocol, seed, subject_index=square_index)
    conditions = {c.key: c for c in protocol.conditions()}
    session = ExperimentSession(
        experiment_id=experiment.id,
        subject_id=subject.id,
        subject_index=subject_index,
        seed=seed,
        schedule=schedule.model_dump(mode="json"),
        schedule_sha256=schedule_sha256(schedule),
        status="scheduled",
        current_slot=0,
        operator=data.operator,
        pilot=data.pilot,
        allocation_row=allocation_row,
        consent_waived=consent_waived,
        created_by=actor,
    )
    db.add(session)
    db.flush()
    for slot in schedule.slots:
        db.add(
            Trial(
                session_id=session.id,
                slot=slot.index,
                attempt=1,
                condition_key=slot.condition_key,
                condition=conditions[slot.condition_key].to_dict(),
                repetition=slot.repetition,
                trial_seed=slot.trial_seed,
                state="pending",
            )
        )
    if experiment.status == "draft":
        experiment.status = "active"
    db.flush()
    audit.record(
        db,
        actor=actor,
        action="session.create",
        entity="session",
        entity_id=session.id,
        after={
            "experiment_id": experiment.id,
            "subject_id": subject.id,
            "seed": seed,
            "schedule_sha256": session.schedule_sha256,
            "operator": data.operator,
            "pilot": data.pilot,
            "allocation_row": allocation_row,
            "consent_at": subject.consent_at,
            "consent_waived": consent_waived,
        },
    )
    return session


def _check_consent(db: Session, protocol: Protocol, subject, data: SessionCreate) -> bool:
    """A person session needs the subject's recorded consent, unless the protocol waives it
    (returns whether it was waived); and a dry run's virtual subject never runs as a person."""
    if data.operator != "person":
        return False
    if repo.is_virtual_subject(db, subject.id):
        raise Conflict(
            f"subject {subject.code} is a virtual subject (it ran a dry run): choose a real subject for a person session",
            field="subject_id",
        )
    if subject.consent_at is not None:
        return False
    if protocol.consent_required:
        raise Conflict(
            f"subject {subject.code} has no recorded consent: record it on the subject's page first "
            "(or use a protocol with consent_required: false)",
            field="subject_id",
        )
    return True


def _metrics(trial: Trial) -> Metrics | None:
    if trial.peak_load_force is None:
        return None
    return Metrics(**{name: getattr(trial, name) for name in METRIC_COLUMNS})


def trial_public(trial: Trial, *, responses=None, provenance: bool = False, condition=None) -> TrialPublic:
    """The trial's JSON; ``condition`` given (already decoded) for a light row without one."""
    return TrialPublic(
        id=trial.id,
        session_id=trial.session_id,
        slot=trial.slot,
        attempt=trial.attempt,
        state=trial.state,
        superseded=trial.superseded,
        condition_key=trial.condition_key,
        condition=trial.condition if condition is None else condition,
        repetition=trial.repetition,
        fault_reason=trial.fault_reason,
        started_at=trial.started_at,
        ended_at=trial.ended_at,
        completed_at=trial.completed_at,
        metrics=_metrics(trial),
        n_samples=trial.n_samples,
        stimulus=trial.stimulus,
        fidelity=trial.fidelity,
        provenance=trial.provenance if provenance else None,
        responses=None if responses is None else [ResponsePublic.model_validate(r) for r in responses],
    )


def session_public(db: Session, session: ExperimentSession) -> SessionPublic:
    trials = repo.trial_summaries(db, session.id)
    conditions = {text: json.loads(text) for text in {t.condition_json for t in trials}}
    subject = subjects.get_subject(db, session.subject_id)
    n_slots = len(session.schedule["slots"])
    done = sum(1 for t in trials if t.state == "complete" and not t.superseded)
    return SessionPublic(
        id=session.id,
        experiment_id=session.experiment_id,
        subject_id=session.subject_id,
        subject_code=subject.code,
        subject_index=session.subject_index,
        operator=session.operator,
        pilot=session.pilot,
        allocation_row=session.allocation_row,
        consent_waived=session.consent_waived,
        seed=session.seed,
        status=session.status,
        current_slot=session.current_slot,
        n_slots=n_slots,
        slots_complete=done,
        schedule_sha256=session.schedule_sha256,
        schedule=session.schedule,
        abandon_reason=session.abandon_reason,
        created_at=session.created_at,
        started_at=session.started_at,
        ended_at=session.ended_at,
        trials=[trial_public(t, condition=conditions[t.condition_json]) for t in trials],
    )


def current_trial(db: Session, session: ExperimentSession) -> Trial | None:
    """The latest attempt of the slot being worked on (None once the session is over)."""
    if session.status in ("complete", "abandoned"):
        return None
    return repo.latest_attempt(db, session.id, session.current_slot)


def _require_open(session: ExperimentSession) -> None:
    if session.status in ("complete", "abandoned"):
        raise Conflict(f"session {session.id} is {session.status}")


def _require_current(db: Session, session: ExperimentSession, trial: Trial) -> None:
    current = current_trial(db, session)
    if current is None or current.id != trial.id:
        where = f"slot {session.current_slot}" if current is not None else "none"
        raise Conflict(f"trial {trial.id} is not the session's current trial (current: {where})")


def begin_run(db: Session, trial_id: int, *, actor: str, stimulus: dict[str, Any] | None = None) -> Trial:
    """pending → running. The caller starts the rig once this has committed.

    An adaptive protocol's trial needs its ``stimulus`` (what the condition's procedure
    presents next: `app.responses.adaptive.begin_run` works it out from the stored
    answers), and so does an optimize protocol's (the setting the search proposes, or an
    arm of the confirmation block); it is stored on the trial for the trial's life.
    """
    trial = get_trial(db, trial_id, for_update=True)
    session = get_session(db, trial.session_id, for_update=True)
    _require_open(session)
    if session.status == "paused":
        raise Conflict(f"session {session.id} is paused; resume it to run trials")
    reap_stale_runs(db, session_id=session.id)
    if trial.state != "pending":
        raise Conflict(f"trial {trial.id} cannot be run: it is {trial.state}")
    _require_current(db, session, trial)
    protocol = protocol_of_session(db, session)
    chosen = protocol.instruments.adaptive_method is not None or protocol.optimize is not None
    if chosen != (stimulus is not None):
        raise ValueError(
            "an adaptive or optimize protocol's trial starts with its stimulus, and only such a trial has one"
        )
    now = utcnow()
    trial.state = "running"
    trial.started_at = now
    trial.stimulus = stimulus
    if session.status == "scheduled":
        session.status = "running"
        session.started_at = now
    db.flush()
    audit.record(
        db,
        actor=actor,
        action="trial.run",
        entity="trial",
        entity_id=trial.id,
        before={"state": "pending"},
        after={"state": "running"} if stimulus is None else {"state": "running", "stimulus": stimulus},
    )
    return trial


def record_run_outcome(
    db: Session,
    trial_id: int,
    *,
    metrics: dict[str, float] | None,
    signals: bytes | None,
    signals_encoding: str | None,
    n_samples: int | None,
    provenance: dict[str, Any],
    fault: str | None,
    fidelity: dict[str, Any] | None = None,
    actor: str = "rig",
) -> Trial | None:
    """Store a finished run: running → awaiting_responses (or complete), or → faulted.

    A run whose trial is no longer running (reaped as stale meanwhile) is dropped and
    ``None`` returned, so a late result never overwrites a decision already taken.
    ``fidelity``: the run's stimulus-fidelity record (`app.sessions.fidelity`), computed
    before this transaction.
    """
    trial = get_trial(db, trial_id, for_update=True)
    if trial.state != "running":
        return None
    session = get_session(db, trial.session_id, for_update=True)
    trial.ended_at = utcnow()
    trial.provenance = provenance
    trial.n_samples = n_samples
    trial.signals = signals
    trial.signals_encoding = signals_encoding
    if fidelity is not None:  # else SQL NULL stays (None would be stored as JSON null)
        trial.fidelity = fidelity
    for name in METRIC_COLUMNS:
        setattr(trial, name, None if metrics is None else metrics.get(name))
    if fault is not None:
        trial.state = "faulted"
        trial.fault_reason = fault
    else:
        protocol = protocol_of_session(db, session)
        trial.state = "awaiting_responses"
        if trial_complete(protocol, [], trial_seed=trial.trial_seed, stimulus=trial.stimulus):  # asks nothing
            complete_trial(db, session, trial)
    db.flush()
    audit.record(
        db,
        actor=actor,
        action="trial.finish",
        entity="trial",
        entity_id=trial.id,
        before={"state": "running"},
        after={
            "state": trial.state,
            "fault_reason": trial.fault_reason,
            "metrics": metrics,
            "n_samples": n_samples,
            "fidelity_flagged": None if fidelity is None else fidelity.get("flagged"),
        },
    )
    return trial


def complete_trial(db: Session, session: ExperimentSession, trial: Trial) -> None:
    """Mark the trial complete and move the session to the next slot (or finish it)."""
    trial.state = "complete"
    trial.completed_at = utcnow()
    if session.current_slot == trial.slot:
        session.current_slot = trial.slot + 1
        _pass_skipped(db, session, trial.completed_at)


def _pass_skipped(db: Session, session: ExperimentSession, now: dt.datetime) -> None:
    """Move ``current_slot`` over skipped slots; the session is complete after the last."""
    n_slots = len(session.schedule["slots"])
    while session.current_slot < n_slots:
        latest = repo.latest_attempt(db, session.id, session.current_slot)
        if latest is None or latest.state != "skipped":
            break
        session.current_slot += 1
    if session.current_slot >= n_slots:
        session.status = "complete"
        session.ended_at = now


def skip_rest_of_condition(
    db: Session, session: ExperimentSession, condition_key: str, *, after_slot: int, actor: str
) -> int:
    """An adaptive condition's run has finished: its pending slots after ``after_slot`` are
    skipped (pending → skipped, never run) and the session passes over them; returns how many."""
    now = utcnow()
    skipped = repo.pending_of_condition(db, session.id, condition_key, after_slot=after_slot)
    for trial in skipped:
        trial.state = "skipped"
        trial.ended_at = now
    if skipped:
        db.flush()
        audit.record(
            db,
            actor=actor,
            action="trial.skip",
            entity="session",
            entity_id=session.id,
            before={"state": "pending"},
            after={
                "state": "skipped",
                "condition_key": condition_key,
                "slots": [t.slot for t in skipped],
                "reason": "the condition's adaptive run has finished",
            },
        )
    _pass_skipped(db, session, now)
    db.flush()
    return len(skipped)


def unskip_rest_of_condition(
    db: Session, session: ExperimentSession, condition_key: str, *, after_slot: int, actor: str
) -> int:
    """The reverse of `skip_rest_of_condition`, when the trial that finished an adaptive run
    is re-run: the condition's skipped slots after ``after_slot`` are pending again
    (skipped → pending); returns how many."""
    unskipped = repo.skipped_of_condition(db, session.id, condition_key, after_slot=after_slot)
    for trial in unskipped:
        trial.state = "pending"
        trial.ended_at = None
    if unskipped:
        db.flush()
        audit.record(
            db,
            actor=actor,
            action="trial.unskip",
            entity="session",
            entity_id=session.id,
            before={"state": "skipped"},
            after={
                "state": "pending",
                "condition_key": condition_key,
                "slots": [t.slot for t in unskipped],
                "reason": "the trial that finished the condition's adaptive run is re-run",
            },
        )
    return len(unskipped)


def rerunnable_complete(db: Session, session: ExperimentSession) -> Trial | None:
    """The completed trial that may be re-run now: the latest one, while nothing after it
    has been run (a re-run must not change the order the later trials were run in).
    Skipped slots (an adaptive run that finished) were never run: the trial before them
    is the latest."""
    if session.status == "abandoned" or session.current_slot == 0:
        return None
    if session.status != "complete":
        current = repo.latest_attempt(db, session.id, session.current_slot)
        if current is None or current.state != "pending":
            return None
    previous = repo.latest_not_skipped_before(db, session.id, session.current_slot)
    if previous is None or previous.state != "complete" or previous.superseded:
        return None
    return None if repo.run_after(db, session.id, previous.slot) else previous


def rerun_trial(db: Session, trial_id: int, *, actor: str, reason: str = "") -> Trial:
    """A new attempt of a trial; the old one is kept in the record, superseded, with its answers.

    A faulted or spoiled (awaiting responses) current trial can be re-run; so can the
    latest completed trial while no later one has been run (a mis-tap on its last
    answer), with a reason: the session goes back to its slot and, if it had ended,
    is running again.
    """
    trial = get_trial(db, trial_id, for_update=True)
    session = get_session(db, trial.session_id, for_update=True)
    reap_stale_runs(db, session_id=session.id)
    before = {"state": trial.state, "attempt": trial.attempt, "session_status": session.status}
    if trial.superseded:
        raise Conflict(f"trial {trial.id} is already superseded: re-run its latest attempt")
    if trial.state == "complete":
        if session.status == "abandoned":
            raise Conflict(f"session {session.id} is abandoned")
        if not reason.strip():
            raise Invalid("reason", "is required to re-run a completed trial: say what spoiled it")
        allowed = rerunnable_complete(db, session)
        if allowed is None or allowed.id != trial.id:
            raise Conflict(
                f"trial {trial.id} cannot be re-run: only the latest completed trial can, "
                "before the next one is run (finish or re-run the current trial first)"
            )
        session.current_slot = trial.slot
        if session.status == "complete":
            session.status = "running"
            session.ended_at = None
    else:
        _require_open(session)
        if trial.state not in ("faulted", "awaiting_responses"):
            raise Conflict(
                f"trial {trial.id} cannot be re-run: it is {trial.state} (faulted, awaiting_responses or complete only)"
            )
        _require_current(db, session, trial)
    trial.superseded = True
    if trial.state == "awaiting_responses":
        trial.state = "superseded"  # it no longer awaits anything
    new = Trial(
        session_id=session.id,
        slot=trial.slot,
        attempt=trial.attempt + 1,
        condition_key=trial.condition_key,
        condition=trial.condition,
        repetition=trial.repetition,
        trial_seed=derive_trial_seed(trial.trial_seed, trial.attempt + 1),
        state="pending",
    )
    db.add(new)
    db.flush()
    audit.record(
        db,
        actor=actor,
        action="trial.rerun",
        entity="trial",
        entity_id=trial.id,
        before=before,
        after={
            # "state" only when it moved (awaiting_responses → superseded): a transition
            **({"state": trial.state} if trial.state != before["state"] else {}),
            "superseded": True,
            "new_trial_id": new.id,
            "attempt": new.attempt,
            "reason": reason,
            "session_status": session.status,
        },
    )
    return new


def _move_session(
    db: Session, session_id: int, *, actor: str, source: str, target: str, action: str, verb: str
) -> ExperimentSession:
    session = get_session(db, session_id, for_update=True)
    if session.status != source:
        raise Conflict(f"session {session.id} cannot be {verb}: it is {session.status}")
    session.status = target
    db.flush()
    audit.record(
        db,
        actor=actor,
        action=action,
        entity="session",
        entity_id=session.id,
        before={"status": source},
        after={"status": target},
    )
    return session


def pause_session(db: Session, session_id: int, *, actor: str) -> ExperimentSession:
    """running → paused: no trial may start until it is resumed (a run under way finishes)."""
    return _move_session(
        db, session_id, actor=actor, source="running", target="paused", action="session.pause", verb="paused"
    )


def resume_session(db: Session, session_id: int, *, actor: str) -> ExperimentSession:
    """paused → running."""
    return _move_session(
        db, session_id, actor=actor, source="paused", target="running", action="session.resume", verb="resumed"
    )


def abandon_session(db: Session, session_id: int, *, actor: str, reason: str) -> ExperimentSession:
    session = get_session(db, session_id, for_update=True)
    _require_open(session)
    before = {"status": session.status}
    session.status = "abandoned"
    session.abandon_reason = reason
    session.ended_at = utcnow()
    db.flush()
    audit.record(
        db,
        actor=actor,
        action="session.abandon",
        entity="session",
        entity_id=session.id,
        before=before,
        after={"status": "abandoned", "reason": reason},
    )
    return session


def _stale_runs(db: Session, session_id: int | None, now: dt.datetime) -> list[Trial]:
    stale = []
    spooled = spool.spooled_trial_ids()  # finished: their outcomes wait to be stored
    for trial in repo.running_trials(db):
        if session_id is not None and trial.session_id != session_id:
            continue
        if trial.id in spooled:
            continue
        duration = protocol_of_session(db, get_session(db, trial.session_id)).trial_duration_s
        if (trial.stimulus or {}).get("comparison") == "rendered":
            duration *= 2  # two lifts
        if trial.started_at is None or (now - trial.started_at).total_seconds() > duration + _stale_run_grace_s():
            stale.append(trial)
    return stale


def has_stale_runs(db: Session, *, now: dt.datetime | None = None) -> bool:
    """Whether some run cannot still be going (a read: the watchdog's cheap check)."""
    return bool(_stale_runs(db, None, now or utcnow()))


def reap_stale_runs(db: Session, *, session_id: int | None = None, now: dt.datetime | None = None) -> int:
    """Fault runs that cannot still be going (their planned end is long past)."""
    now = now or utcnow()
    stale = _stale_runs(db, session_id, now)
    if not stale:
        return 0
    # Every row lock first, in id order, so that two reapers (or a reaper and a request
    # holding one of the rows) never wait on each other in a cycle. A run that ended
    # while we waited for its row is left alone.
    reaped = 0
    for trial in repo.lock_trials(db, [t.id for t in stale]):
        if trial.state != "running":
            continue
        trial.state = "faulted"
        trial.ended_at = now
        trial.fault_reason = LOST_RUN_FAULT
        audit.record(
            db,
            actor="system",
            action="trial.fault",
            entity="trial",
            entity_id=trial.id,
            before={"state": "running"},
            after={"state": "faulted", "fault_reason": trial.fault_reason},
        )
        reaped += 1
    if reaped:
        db.flush()
    return reaped


def experiment_allocation(db: Session, experiment_id: int) -> allocation.Allocation | None:
    """Who holds each Latin / Williams row of the experiment (None for a design without rows)."""
    rows = allocation.n_rows(experiments.protocol_of(db, experiment_id))
    if rows is None:
        return None
    codes = {s.id: s.code for s in subjects.list_subjects(db)}
    held = [
        (s.id, codes.get(s.subject_id, "?"), s.operator, s.pilot, s.allocation_row, s.status)
        for s in repo.list_sessions(db, experiment_id)
    ]
    return allocation.allocation(rows, held)


def virtual_subject_ids(db: Session) -> set[int]:
    """Subjects who ran a dry run: never offered for a person session."""
    return repo.virtual_subject_ids(db)


def list_sessions(db: Session, experiment_id: int) -> list[ExperimentSession]:
    """The experiment's sessions in enrolment order (404 for an unknown experiment)."""
    experiments.get_experiment(db, experiment_id)
    return repo.list_sessions(db, experiment_id)


def trial_signals(db: Session, trial_id: int) -> tuple[bytes | None, str | None]:
    """The trial's stored signal blob and its encoding, without loading the trial row."""
    return repo.trial_signals(db, trial_id)


# --- imported sessions: data collected elsewhere (app.exports.importer) -----------------


@dataclass
class ImportedTrial:
    """A complete attempt of data collected elsewhere: its slot, metrics and stimulus."""

    slot: int
    attempt: int
    condition_key: str
    condition: dict[str, Any]
    repetition: int
    trial_seed: int
    provenance: dict[str, Any]
    metrics: dict[str, float]
    stimulus: dict[str, Any] | None = None


@dataclass
class ImportedSession:
    """A complete session of data collected elsewhere (schedule method ``import``)."""

    subject_id: int
    subject_index: int
    seed: int
    schedule: Schedule
    trials: list[ImportedTrial]


def store_imported_sessions(
    db: Session, experiment_id: int, sessions: list[ImportedSession], *, actor: str, now: dt.datetime
) -> list[tuple[int, list[int]]]:
    """Store complete imported sessions and their trials in a few statements: (session id, trial ids) of each.

    One audit event (``session.import``) names the batch: its session ids and counts.
    """
    session_ids = repo.insert_sessions(
        db,
        [
            {
                "experiment_id": experiment_id,
                "subject_id": s.subject_id,
                "subject_index": s.subject_index,
                "seed": s.seed,
                "schedule": s.schedule.model_dump(mode="json"),
                "schedule_sha256": schedule_sha256(s.schedule),
                "status": "complete",
                "current_slot": (max(slot.index for slot in s.schedule.slots) + 1) if s.schedule.slots else 0,
                "operator": "person",
                "pilot": False,
                "consent_waived": False,
                "created_by": actor,
                "created_at": now,
                "ended_at": now,
            }
            for s in sessions
        ],
    )
    rows = [
        {
            "session_id": session_id,
            "slot": t.slot,
            "attempt": t.attempt,
            "condition_key": t.condition_key,
            "condition": t.condition,
            "repetition": t.repetition,
            "trial_seed": t.trial_seed,
            "state": "complete",
            "superseded": False,
            "created_at": now,
            "completed_at": now,
            "provenance": t.provenance,
            "stimulus": t.stimulus,
            **{name: t.metrics.get(name) for name in METRIC_COLUMNS},
        }
        for session_id, s in zip(session_ids, sessions, strict=True)
        for t in s.trials
    ]
    trial_ids = repo.insert_trials(db, rows)
    session_id_of = {id(s): session_id for session_id, s in zip(session_ids, sessions, strict=True)}
    out, start = [], 0
    for s in sessions:
        out.append((session_id_of[id(s)], trial_ids[start : start + len(s.trials)]))
        start += len(s.trials)
    audit.record(
        db,
        actor=actor,
        action="session.import",
        entity="experiment",
        entity_id=experiment_id,
        after={"session_ids": session_ids, "sessions": len(session_ids), "trials": len(trial_ids)},
    )
    return out


def publish_imported_sessions(db: Session, holding_experiment_id: int, experiment_id: int, *, actor: str) -> int:
    """Move an import's staged sessions to their experiment, after the sessions already there.

    A subject that has gained a session there in the meantime is a `Conflict` (nothing moves).
    """
    staged = repo.session_subject_ids(db, holding_experiment_id)
    taken = repo.subjects_with_session(db, experiment_id, staged)
    if taken:
        codes = sorted(subjects.get_subject(db, i).code for i in taken[:5])
        raise Conflict(f"subject(s) {', '.join(codes)} got a session in this experiment during the import")
    offset = repo.count_sessions(db, experiment_id)
    moved = repo.move_sessions(db, holding_experiment_id, experiment_id, index_offset=offset)
    audit.record(
        db,
        actor=actor,
        action="session.import_publish",
        entity="experiment",
        entity_id=experiment_id,
        after={"from_experiment_id": holding_experiment_id, "sessions": moved, "first_subject_index": offset},
    )
    return moved


def discard_imported_sessions(db: Session, holding_experiment_id: int, *, limit: int, actor: str) -> int:
    """Delete up to ``limit`` staged sessions of a discarded import (trials and answers with them)."""
    n = repo.delete_some_sessions(db, holding_experiment_id, limit)
    if n:
        audit.record(
            db,
            actor=actor,
            action="session.import_discard",
            entity="experiment",
            entity_id=holding_experiment_id,
            after={"sessions": n},
        )
    return n


def subjects_in_any_session(db: Session, subject_ids: list[int]) -> set[int]:
    """Which of these subjects have a session anywhere."""
    return repo.subjects_in_any_session(db, subject_ids)
