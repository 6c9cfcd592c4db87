"""A hypothesis state machine over the trial lifecycle, at the service level.

Steps: run, fault, start-and-lose a run, reap it, a late outcome for a reaped run,
re-run, answer, retry (same key and body), duplicate (same key, other body), a second
answer to the same prompt, an answer to a trial that is not awaiting responses, reload,
restart (a new ``Database`` on the same file or PostgreSQL database). After every step:
an acknowledged answer is stored exactly once and nothing unacknowledged is stored, each
slot has one live (non-superseded) attempt, ``current_slot`` is the number of complete
slots, states only moved along the allowed transitions, and the audit chain verifies.
"""

from __future__ import annotations

import datetime as dt
import itertools

import pytest
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant, precondition, rule, run_state_machine_as_test
from sqlalchemy import func, select

from app.accounts import service as accounts
from app.audit.models import AuditEvent
from app.audit.service import verify
from app.db import Database, utcnow
from app.errors import Conflict, Invalid
from app.experiments import service as experiments
from app.experiments.schemas import ExperimentCreate
from app.protocols import Protocol
from app.responses import service as responses
from app.responses.models import Response
from app.sessions import service as sessions
from app.sessions.models import ExperimentSession, Trial
from app.sessions.runner import run_trial_now
from app.sessions.schemas import SessionCreate
from app.subjects import service as subjects
from app.subjects.schemas import Consent, SubjectCreate
from tests.sessions.helpers import small_protocol

ANSWERS = {
    "m": {"kind": "maneuverability", "value": 1},
    "motion": {"kind": "performance", "criterion": "motion", "value": 2},
    "safety": {"kind": "performance", "criterion": "safety", "value": -1},
}
OTHER_BODY = {"kind": "maneuverability", "value": 3}
# One step: state → the states a trial may move to. A trial never leaves "complete" or
# "faulted" (a re-run supersedes it and keeps its state); one re-run while awaiting
# responses becomes "superseded". Each audited transition must be one step; states
# observed between rules (a rule may take several steps) must be reachable.
STEP = {
    "pending": {"running"},
    "running": {"awaiting_responses", "faulted", "complete"},
    "awaiting_responses": {"complete", "superseded"},
    "faulted": set(),
    "complete": set(),
    "superseded": set(),
}


def _reachable(state: str) -> set[str]:
    seen, todo = {state}, [state]
    while todo:
        for nxt in STEP[todo.pop()]:
            if nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)
    return seen


REACHABLE = {state: _reachable(state) for state in STEP}
ACTOR = "machine"


def _seed(db: Database) -> int:
    doc = small_protocol(
        repetitions=3,
        trial_duration_s=0.3,
        instruments={"maneuverability": True, "performance": {"criteria": ["motion", "safety"]}},
    )
    with db.unit_of_work() as s:
        accounts.create_user(s, ACTOR, "machine-password-1", "experimenter", actor="test")
        e = experiments.create_experiment(
            s, ExperimentCreate(name="machine", protocol=Protocol.model_validate(doc)), actor="test"
        )
        subject = subjects.create_subject(s, SubjectCreate(code="M01", consent=Consent(by="test")), actor="test")
        return sessions.create_session(s, e.id, SessionCreate(subject_id=subject.id), actor="test").id


class TrialLifecycle(RuleBasedStateMachine):
    make_database_url = None  # set by the test: the conftest factory of fresh databases

    def __init__(self):
        super().__init__()
        self.url = type(self).make_database_url()
        self.db = Database(self.url)
        self.session_id = _seed(self.db)
        self.acked: dict[str, tuple[int, int, dict]] = {}  # key → (response id, trial id, body)
        self.seen: dict[int, tuple[str, bool]] = {}  # trial id → (state, superseded) last observed
        self.keys = itertools.count()
        self.reaped: list[int] = []

    def teardown(self):
        self.db.dispose()

    # -- helpers ------------------------------------------------------------------
    def current(self) -> tuple[ExperimentSession, Trial | None]:
        with self.db.unit_of_work(write=False) as s:
            session = sessions.get_session(s, self.session_id)
            return session, sessions.current_trial(s, session)

    def current_state(self) -> str | None:
        _session, trial = self.current()
        return None if trial is None else trial.state

    def answered(self, trial_id: int) -> set[str]:
        return {key for key, (_rid, tid, _b) in self.acked.items() if tid == trial_id}

    def next_key(self, name: str) -> str:
        return f"k{next(self.keys)}-{name}"

    def submit(self, trial_id: int, body: dict, key: str):
        with self.db.unit_of_work() as s:
            return responses.submit_answer(s, trial_id, body, key=key, actor=ACTOR)

    # -- rules --------------------------------------------------------------------
    @precondition(lambda self: self.current_state() == "pending")
    @rule()
    def run(self):
        _session, trial = self.current()
        with self.db.unit_of_work() as s:
            sessions.begin_run(s, trial.id, actor=ACTOR)
        run_trial_now(self.db, trial.id)  # the runner's job body, on the simulated rig
        _session, after = self.current()
        assert after.id == trial.id and after.state == "awaiting_responses", after.state

    @precondition(lambda self: self.current_state() == "pending")
    @rule()
    def fault(self):
        _session, trial = self.current()
        with self.db.unit_of_work() as s:
            sessions.begin_run(s, trial.id, actor=ACTOR)
        with self.db.unit_of_work() as s:
            sessions.record_run_outcome(
                s,
                trial.id,
                metrics=None,
                signals=None,
                signals_encoding=None,
                n_samples=12,
                provenance={"rig_mode": "test"},
                fault="injected: force sensor saturated",
            )
        with self.db.unit_of_work(write=False) as s:
            t = sessions.get_trial(s, trial.id)
            assert t.state == "faulted" and t.fault_reason == "injected: force sensor saturated" and t.n_samples == 12

    @precondition(lambda self: self.current_state() == "pending")
    @rule()
    def start_and_lose(self):
        """The run starts, then the process running it dies (no outcome is ever stored)."""
        _session, trial = self.current()
        with self.db.unit_of_work() as s:
            sessions.begin_run(s, trial.id, actor=ACTOR)

    @precondition(lambda self: self.current_state() == "running")
    @rule()
    def reap(self):
        """The next server process faults the lost run (its planned end is long past)."""
        _session, trial = self.current()
        with self.db.unit_of_work() as s:
            assert sessions.reap_stale_runs(s, now=utcnow() + dt.timedelta(hours=1)) == 1
        self.reaped.append(trial.id)
        assert self.current()[1].state == "faulted"

    @precondition(lambda self: bool(self.reaped))
    @rule()
    def late_outcome(self):
        """The lost run's result arrives after all: it must not overwrite the fault."""
        trial_id = self.reaped[-1]
        with self.db.unit_of_work() as s:
            stored = sessions.record_run_outcome(
                s,
                trial_id,
                metrics={"peak_load_force": 1.0},
                signals=None,
                signals_encoding=None,
                n_samples=3,
                provenance={},
                fault=None,
            )
        assert stored is None

    @precondition(lambda self: self.current_state() in ("faulted", "awaiting_responses"))
    @rule()
    def rerun(self):
        _session, trial = self.current()
        with self.db.unit_of_work() as s:
            new = sessions.rerun_trial(s, trial.id, actor=ACTOR, reason="machine")
            new_id = new.id
        _session, after = self.current()
        assert after.id == new_id and after.state == "pending" and after.attempt == trial.attempt + 1

    def rerunnable_complete(self) -> int | None:
        with self.db.unit_of_work(write=False) as s:
            trial = sessions.rerunnable_complete(s, sessions.get_session(s, self.session_id))
            return None if trial is None else trial.id

    @precondition(lambda self: self.rerunnable_complete() is not None)
    @rule()
    def rerun_completed(self):
        """A mis-tap on the last answer: the latest completed trial is run again."""
        trial_id = self.rerunnable_complete()
        with self.db.unit_of_work() as s:
            new = sessions.rerun_trial(s, trial_id, actor=ACTOR, reason="mis-tap")
            new_id, slot = new.id, new.slot
        session, after = self.current()
        assert after.id == new_id and after.state == "pending" and session.current_slot == slot
        assert session.status == "running"

    @precondition(lambda self: self.current_state() == "awaiting_responses")
    @rule(name=st.sampled_from(sorted(ANSWERS)))
    def answer(self, name):
        _session, trial = self.current()
        done = {k.rsplit("-", 1)[1] for k in self.answered(trial.id)}
        key = self.next_key(name)
        if name in done:
            # a second answer to the same prompt under a new key: refused, nothing stored
            with pytest.raises(Invalid):
                self.submit(trial.id, ANSWERS[name], key)
            return
        stored = self.submit(trial.id, ANSWERS[name], key)
        assert not stored.replayed
        self.acked[key] = (stored.response.id, trial.id, ANSWERS[name])

    @precondition(lambda self: bool(self.acked))
    @rule(data=st.data())
    def retry(self, data):
        """The tablet did not see the acknowledgement and sends the same request again."""
        key = data.draw(st.sampled_from(sorted(self.acked)))
        rid, tid, body = self.acked[key]
        stored = self.submit(tid, body, key)
        assert stored.replayed and stored.response.id == rid

    @precondition(lambda self: bool(self.acked))
    @rule(data=st.data())
    def duplicate_key_other_body(self, data):
        key = data.draw(st.sampled_from(sorted(self.acked)))
        _rid, tid, body = self.acked[key]
        other = OTHER_BODY if body != OTHER_BODY else ANSWERS["motion"]
        with pytest.raises(Invalid):
            self.submit(tid, other, key)

    @precondition(lambda self: self.current_state() in ("pending", "running", "faulted"))
    @rule()
    def answer_not_awaiting(self):
        _session, trial = self.current()
        with pytest.raises(Conflict):
            self.submit(trial.id, ANSWERS["m"], self.next_key("m"))

    @rule()
    def reload(self):
        with self.db.unit_of_work(write=False) as s:
            public = sessions.session_public(s, sessions.get_session(s, self.session_id))
        live = [t for t in public.trials if not t.superseded]
        assert public.slots_complete == sum(1 for t in live if t.state == "complete")
        assert public.current_slot == public.slots_complete

    @rule()
    def restart(self):
        """A new process: a new engine on the same database, then start-up recovery."""
        self.db.dispose()
        self.db = Database(self.url)
        from app.sessions.runner import TrialRunner

        runner = TrialRunner(self.db)
        runner.recover()  # reaps only runs past their grace: a just-lost run stays running
        runner.shutdown()

    # -- invariants ---------------------------------------------------------------
    @invariant()
    def acknowledged_answers_exactly_once(self):
        with self.db.unit_of_work(write=False) as s:
            rows = s.execute(select(Response.id, Response.idempotency_key, Response.trial_id)).all()
        by_key = {}
        for rid, key, tid in rows:
            assert key not in by_key, f"{key} stored twice"
            by_key[key] = (rid, tid)
        assert by_key == {k: (rid, tid) for k, (rid, tid, _b) in self.acked.items()}

    @invariant()
    def one_live_attempt_per_slot_and_resume_point(self):
        with self.db.unit_of_work(write=False) as s:
            session = sessions.get_session(s, self.session_id)
            trials = s.scalars(select(Trial).where(Trial.session_id == self.session_id)).all()
            n_slots = len(session.schedule["slots"])
            per_slot = s.execute(
                select(Trial.slot, func.count())
                .where(Trial.session_id == self.session_id, Trial.superseded.is_(False))
                .group_by(Trial.slot)
            ).all()
        assert sorted(per_slot) == [(slot, 1) for slot in range(n_slots)]
        complete = sorted(t.slot for t in trials if not t.superseded and t.state == "complete")
        assert complete == list(range(len(complete)))
        assert session.current_slot == len(complete)
        assert session.status == ("complete" if len(complete) == n_slots else session.status)
        for t in trials:
            old_state, old_superseded = self.seen.get(t.id, ("pending", False))
            assert t.state in REACHABLE[old_state], f"trial {t.id}: {old_state} → {t.state}"
            assert t.superseded or not old_superseded, f"trial {t.id} came back from superseded"
            self.seen[t.id] = (t.state, t.superseded)

    @invariant()
    def audit_chain_whole_and_transitions_one_step(self):
        with self.db.unit_of_work(write=False) as s:
            report = verify(s)
            events = s.scalars(select(AuditEvent).where(AuditEvent.entity == "trial")).all()
        assert report.ok, report
        for e in events:
            if e.before and e.after and "state" in e.before and "state" in e.after:
                assert e.after["state"] in STEP[e.before["state"]], (e.action, e.before, e.after)


def test_trial_lifecycle_state_machine(make_database_url):
    TrialLifecycle.make_database_url = staticmethod(make_database_url)
    run_state_machine_as_test(
        TrialLifecycle,
        settings=settings(
            max_examples=20,
            stateful_step_count=30,
            deadline=None,
            database=None,
            derandomize=True,
            suppress_health_check=list(HealthCheck),
        ),
    )
