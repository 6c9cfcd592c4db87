"""Crash consistency: SIGKILL the server at random moments while 20 clients answer.

Every answer the server acknowledged exists exactly once afterwards, none twice, the
database and the audit chain are intact, and every session resumes at the right trial.
"""

from __future__ import annotations

import random
import threading
import time

import httpx
from sqlalchemy import func, select

from app.accounts import service as accounts
from app.audit.service import verify
from app.db import Database
from app.experiments import service as experiments
from app.experiments.schemas import ExperimentCreate
from app.protocols import Protocol
from app.responses.models import Response
from app.sessions import service as sessions
from app.sessions.models import ExperimentSession, Trial
from app.sessions.schemas import SessionCreate
from app.subjects import service as subjects
from app.subjects.schemas import Consent, SubjectCreate
from tests.sessions.helpers import small_protocol
from tests.support.server import LiveServer

N_CLIENTS = 20
KILLS = 5
ANSWERS = [
    ("m", {"kind": "maneuverability", "value": 1}),
    ("motion", {"kind": "performance", "criterion": "motion", "value": 2}),
    ("safety", {"kind": "performance", "criterion": "safety", "value": -1}),
]
DURATION = 0.5
# A run is taken as lost GRACE s after its planned end. The first run in a fresh server
# process loads numba's compiled kernels (about 2 s on the 2-core CI machine, more when
# it is busy), and up to 20 runs queue behind it for the runner's two threads: a grace
# of 1 s reaped those healthy runs as lost, their re-runs queued again, and the sessions
# never finished (a livelock of reaps). Under heavy machine load 5 s still livelocked on
# PostgreSQL; 10 s does not, and a lost run's wait stays short beside the restarts.
GRACE = 10.0
DEADLINE_S = 240


def _seed(database_url: str) -> tuple[str, list[int]]:
    db = Database(database_url)
    doc = small_protocol(
        repetitions=2,
        trial_duration_s=DURATION,
        instruments={"maneuverability": True, "performance": {"criteria": ["motion", "safety"]}},
    )
    session_ids = []
    with db.unit_of_work() as s:
        user = accounts.create_user(s, "crash", "crash-test-password", "experimenter", actor="test")
        _t, token = accounts.create_api_token(s, "crash", actor="test")
        e = experiments.create_experiment(
            s, ExperimentCreate(name="crash", protocol=Protocol.model_validate(doc)), actor="crash", owner_id=user.id
        )
        for i in range(N_CLIENTS):
            subj = subjects.create_subject(s, SubjectCreate(code=f"C{i:02d}", consent=Consent(by="test")), actor="test")
            session_ids.append(sessions.create_session(s, e.id, SessionCreate(subject_id=subj.id), actor="test").id)
    db.dispose()
    return token, session_ids


class Client(threading.Thread):
    """Runs its session to the end, retrying whatever was not acknowledged."""

    def __init__(self, url: str, token: str, session_id: int, deadline: float):
        super().__init__(daemon=True)
        self.http = httpx.Client(base_url=url, headers={"Authorization": f"Bearer {token}"}, timeout=5.0)
        self.session_id = session_id
        self.deadline = deadline
        self.acked: dict[str, int] = {}
        self.error: str | None = None
        self.done = False
        self.server_errors: list[str] = []
        self.running_since: dict[int, float] = {}

    def _call(self, method: str, url: str, **kw) -> httpx.Response:
        r = self.http.request(method, url, **kw)
        if r.status_code >= 500:
            # a 5xx is never an acceptable answer, even during a crash (that is a transport error)
            self.server_errors.append(f"{method} {url}: {r.status_code} {r.text[:200]}")
            raise AssertionError(self.server_errors[-1])
        return r

    def _step(self) -> bool:
        s = self._call("GET", f"/api/v1/sessions/{self.session_id}").json()
        if s["status"] == "complete":
            return True
        trial = [t for t in s["trials"] if t["slot"] == s["current_slot"] and not t["superseded"]][-1]
        tid, state = trial["id"], trial["state"]
        if state == "pending":
            self._call("POST", f"/api/v1/trials/{tid}/run")
        elif state == "running":
            # A lost run is faulted only when the session is next touched; poke it with a
            # rerun once it is overdue. Not sooner: a rerun of a run that has just finished
            # (awaiting_responses) would spoil a good trial.
            first_seen = self.running_since.setdefault(tid, time.monotonic())
            time.sleep(0.25)
            if time.monotonic() - first_seen > DURATION + GRACE + 0.5:
                self._call("POST", f"/api/v1/trials/{tid}/rerun")  # 409 unless the run is stale
        elif state == "faulted":
            self._call("POST", f"/api/v1/trials/{tid}/rerun")
        elif state == "awaiting_responses":
            given = {
                (r["kind"], r["criterion"]) for r in self._call("GET", f"/api/v1/trials/{tid}").json()["responses"]
            }
            for name, body in ANSWERS:
                key = f"s{self.session_id}-t{tid}-{name}"
                if (body["kind"], body.get("criterion")) in given and key in self.acked:
                    continue
                r = self._call("POST", f"/api/v1/trials/{tid}/responses", json=body, headers={"Idempotency-Key": key})
                if r.status_code in (200, 201):
                    if key in self.acked:
                        assert self.acked[key] == r.json()["id"], "a replay returned another row"
                    self.acked[key] = r.json()["id"]
                elif r.status_code == 409:
                    break  # the trial completed meanwhile
                else:
                    raise AssertionError(f"unexpected {r.status_code}: {r.text}")
        return False

    def run(self) -> None:
        try:
            while time.monotonic() < self.deadline:
                try:
                    if self._step():
                        self.done = True
                        return
                except (httpx.TransportError, ValueError):
                    time.sleep(0.1)  # the server is down or restarting: retry
            self.error = "deadline passed"
        except AssertionError as exc:
            self.error = str(exc)


def _check_resume_points(db: Database) -> None:
    """Every session points at its first slot without a complete live attempt."""
    with db.unit_of_work(write=False) as s:
        for session in s.scalars(select(ExperimentSession)):
            live = s.scalars(select(Trial).where(Trial.session_id == session.id, Trial.superseded.is_(False))).all()
            complete = sorted(t.slot for t in live if t.state == "complete")
            assert complete == list(range(len(complete))), f"session {session.id}: complete slots {complete}"
            assert session.current_slot == len(complete), (
                f"session {session.id} resumes at slot {session.current_slot}, {len(complete)} slots complete"
            )
            by_slot = {}
            for t in live:
                by_slot[t.slot] = by_slot.get(t.slot, 0) + 1
            assert all(n == 1 for n in by_slot.values()), f"session {session.id}: live attempts {by_slot}"


def test_sigkill_during_answers_loses_and_doubles_nothing(database_url, tmp_path):
    token, session_ids = _seed(database_url)
    server = LiveServer(database_url=database_url, data_dir=tmp_path)
    server.extra_env = {"ASSISTLAB_STALE_RUN_GRACE_S": str(GRACE)}
    server.start()
    rng = random.Random(20261213)
    deadline = time.monotonic() + DEADLINE_S
    clients = [Client(server.url, token, sid, deadline) for sid in session_ids]
    check_db = Database(database_url)
    t0 = time.monotonic()
    try:
        for c in clients:
            c.start()
        for _ in range(KILLS):
            time.sleep(rng.uniform(0.3, 1.5))
            server.kill()
            _check_resume_points(check_db)  # what the next process finds on disk
            server.start()
        t_kills = time.monotonic() - t0
        for c in clients:
            c.join(timeout=max(1.0, deadline - time.monotonic()))
        print(
            f"crash test: {KILLS} kills and restarts in {t_kills:.1f} s, all sessions done "
            f"{time.monotonic() - t0:.1f} s after the start"
        )
    finally:
        server.kill()
    problems = [
        f"session {c.session_id}: {c.error} ({len(c.acked)} answers acknowledged)" for c in clients if not c.done
    ]
    if problems:
        with check_db.engine.connect() as conn:
            states = conn.exec_driver_sql("SELECT state, count(*) FROM trials GROUP BY state").all()
        problems.append(f"trial states: {states}")
    check_db.dispose()
    assert not problems, problems

    db = Database(database_url)
    try:
        with db.unit_of_work(write=False) as s:
            rows = s.execute(select(Response.idempotency_key, func.count()).group_by(Response.idempotency_key)).all()
            counts = dict(rows)
            for c in clients:
                for key, rid in c.acked.items():
                    assert counts.get(key) == 1, f"acknowledged {key} stored {counts.get(key, 0)} times"
                    assert s.get(Response, rid).idempotency_key == key
            assert all(n == 1 for n in counts.values())
            # every complete trial has exactly one answer per instrument
            per_trial = s.execute(
                select(Response.trial_id, Response.kind, Response.criterion, func.count())
                .where(Response.retracted_at.is_(None))
                .group_by(Response.trial_id, Response.kind, Response.criterion)
            ).all()
            assert all(n == 1 for *_k, n in per_trial)
            for session in s.scalars(select(ExperimentSession)):
                assert session.status == "complete" and session.current_slot == len(session.schedule["slots"])
                live = s.scalars(select(Trial).where(Trial.session_id == session.id, Trial.superseded.is_(False))).all()
                assert sorted(t.slot for t in live) == list(range(len(session.schedule["slots"])))
                assert all(t.state == "complete" for t in live)
            report = verify(s)
            assert report.ok, report
        if db.is_sqlite:
            with db.engine.connect() as conn:
                assert conn.exec_driver_sql("PRAGMA integrity_check").scalar() == "ok"
    finally:
        db.dispose()
