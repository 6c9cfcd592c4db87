"""A finished run's outcome is never lost, through the real server: when the database takes no
writes for longer than the busy timeout (another process holds SQLite's write lock), the
outcome waits in DATA_DIR/outcomes and is stored once writes are accepted again; and an
outcome spooled by a process that was then killed is stored by the next one at start-up.
The trial ends with its samples, not faulted as lost."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import time

import httpx
import pytest

from app.accounts import service as accounts
from app.sessions import service as sessions
from app.sessions import spool
from app.sessions.models import Trial
from app.sessions.runner import TrialRunner
from tests.sessions.helpers import small_protocol
from tests.support.server import LiveServer

DURATION = 3.0
BUSY_S = 1.0
HOLD_S = 8.0  # longer than the busy timeout and than every retry of the run's store (5.5 s)

# Holds the database's write lock as the sqlite3 shell or a CLI import would: SQLite's own
# lock ("sqlite"), or AssistLab's writers' turn and then SQLite's lock ("gate").
HOLDER = """
import fcntl, os, sqlite3, sys
path, how, trial_id = sys.argv[1], sys.argv[2], int(sys.argv[3])
conn = sqlite3.connect(path, isolation_level=None, timeout=30)
print("ready", flush=True)
sys.stdin.readline()
if how == "gate":
    fd = os.open(path + "-writer.lock", os.O_RDWR | os.O_CREAT, 0o600)
    fcntl.flock(fd, fcntl.LOCK_EX)
conn.execute("BEGIN IMMEDIATE")
state = conn.execute("SELECT state FROM trials WHERE id = ?", (trial_id,)).fetchone()[0]
print("holding", state, flush=True)
sys.stdin.readline()
conn.execute("ROLLBACK")
"""


def _setup(api: httpx.Client) -> int:
    doc = small_protocol(trial_duration_s=DURATION, instruments={"maneuverability": True})
    e = api.post("/api/v1/experiments", json={"name": "spool", "protocol": doc}).json()
    subject = api.post("/api/v1/subjects", json={"code": "S01", "consent": {"by": "test"}}).json()
    s = api.post(f"/api/v1/experiments/{e['id']}/sessions", json={"subject_id": subject["id"]}).json()
    return s["trials"][0]["id"]


def _wait_state(api: httpx.Client, trial_id: int, leaving: str, timeout: float) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        r = api.get(f"/api/v1/trials/{trial_id}")
        assert r.status_code < 500, r.text
        if r.status_code == 200 and r.json()["state"] != leaving:
            return r.json()
        time.sleep(0.2)
    raise AssertionError(f"trial {trial_id} still {leaving} after {timeout} s")


@pytest.mark.parametrize("how", ["sqlite", "gate"])
def test_an_outcome_that_finds_the_database_locked_is_stored_later(database, database_url, tmp_path, how):
    if not database.is_sqlite:
        pytest.skip("holds SQLite's one write lock; PostgreSQL writers wait on rows")
    with database.unit_of_work() as s:
        accounts.create_user(s, "spool", "spool-test-password", "experimenter", actor="test")
        _t, token = accounts.create_api_token(s, "spool", actor="test")
    server = LiveServer(database_url=database_url, data_dir=tmp_path)
    # a grace of 1 s: the watchdog looks for lost runs every 0.33 s and would fault the
    # trial at once if its spooled outcome did not count as finished
    server.extra_env = {
        "ASSISTLAB_RIG": "sim-paced",
        "ASSISTLAB_BUSY_TIMEOUT_S": str(BUSY_S),
        "ASSISTLAB_STALE_RUN_GRACE_S": "1",
    }
    holder = None
    try:
        server.start(timeout=180)
        api = httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {token}"}, timeout=30)
        trial_id = _setup(api)
        path = database.engine.url.database
        holder = subprocess.Popen(
            [sys.executable, "-c", HOLDER, path, how, str(trial_id)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert holder.stdout.readline().strip() == "ready"
        assert api.post(f"/api/v1/trials/{trial_id}/run").status_code == 202
        holder.stdin.write("take the lock\n")
        holder.stdin.flush()
        assert holder.stdout.readline().strip() == "holding running"  # the run has not ended yet
        spooled = tmp_path / "outcomes" / f"trial-{trial_id}.json"
        deadline = time.monotonic() + 120  # the paced run's process starts slowly on a busy machine
        while not spooled.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert spooled.exists(), "the finished run's outcome was not spooled"
        assert stat.S_IMODE(os.stat(spooled).st_mode) == 0o600
        assert json.loads(spooled.read_text())["outcome"]["n_samples"] > 0
        time.sleep(HOLD_S)  # every try to store it fails meanwhile
        assert spooled.exists(), "the outcome left the spool while the database was locked"
        holder.stdin.write("\n")
        holder.stdin.flush()
        assert holder.wait(timeout=30) == 0
        trial = _wait_state(api, trial_id, "running", timeout=60)
    finally:
        if holder is not None and holder.poll() is None:
            holder.kill()
        log = server.log_path.read_text() if server.log_path else ""
        server.kill()
    assert trial["state"] == "awaiting_responses", trial
    assert trial["fault_reason"] is None
    assert not spooled.exists()
    assert "storing the run's outcome failed" in log  # every failure is logged
    with database.unit_of_work(write=False) as s:
        stored = s.get(Trial, trial_id)
        assert stored.n_samples and stored.n_samples > 0
        assert stored.signals is not None and stored.ended_at is not None


def test_an_outcome_spooled_before_a_kill_is_stored_at_start_up(database, database_url, tmp_path):
    """The spool survives the process: the next server stores it before its watchdog faults anything."""
    with database.unit_of_work() as s:
        accounts.create_user(s, "spool", "spool-test-password", "experimenter", actor="test")
        _t, token = accounts.create_api_token(s, "spool", actor="test")
    server = LiveServer(database_url=database_url, data_dir=tmp_path)
    server.extra_env = {"ASSISTLAB_STALE_RUN_GRACE_S": "0"}
    try:
        server.start(timeout=180)
        api = httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {token}"}, timeout=30)
        trial_id = _setup(api)
    finally:
        server.kill()
    # what a killed process leaves: the trial running in the database, its outcome spooled
    with database.unit_of_work() as s:
        sessions.begin_run(s, trial_id, actor="test")
    TrialRunner(database, data_dir=tmp_path).shutdown()  # the spool of this data directory
    fields = {
        "metrics": None,
        "signals": b"\x00\x01samples",
        "signals_encoding": "test",
        "n_samples": 2,
        "provenance": {"rig_mode": "sim"},
        "fault": None,
    }
    assert spool.save(trial_id, fields)
    spool.configure(None)
    time.sleep(DURATION + 0.5)  # past its planned end: with a grace of 0 it counts as lost at once
    try:
        server.start(timeout=180)
        trial = api.get(f"/api/v1/trials/{trial_id}").json()
    finally:
        server.kill()
    assert trial["state"] == "awaiting_responses", trial
    assert not (tmp_path / "outcomes" / f"trial-{trial_id}.json").exists()
    with database.unit_of_work(write=False) as s:
        stored = s.get(Trial, trial_id)
        assert stored.n_samples == 2 and stored.signals == b"\x00\x01samples"
