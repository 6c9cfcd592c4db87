"""SQLite writers take turns at `app.db.WriterGate` (a process lock, then a flock of
``<database>-writer.lock``) instead of polling in SQLite's busy handler."""

from __future__ import annotations

import fcntl
import os
import subprocess
import sys
import threading
import time

import pytest
from sqlalchemy import event, text

from app.db import Database, writer_gate
from app.errors import ServiceBusy


@pytest.fixture
def db(tmp_path):
    database = Database(f"sqlite:///{tmp_path / 'gate.db'}")
    with database.unit_of_work() as s:
        s.execute(text("CREATE TABLE t (n INTEGER, who TEXT)"))
    yield database
    database.dispose()


def _lock_is_free(database: Database) -> bool:
    fd = os.open(writer_gate(database.engine).path, os.O_RDWR)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return True
    finally:
        os.close(fd)


@pytest.mark.nodb
def test_the_turn_spans_the_transaction_and_ends_after_its_commit(db):
    seen_at_commit = []
    # the engine's "commit" event fires just before the DBAPI COMMIT: still our turn then
    event.listen(db.engine, "commit", lambda conn: seen_at_commit.append(_lock_is_free(db)))
    with db.unit_of_work() as s:
        s.execute(text("INSERT INTO t VALUES (1, 'main')"))
        assert not _lock_is_free(db)
    assert seen_at_commit == [False]
    assert _lock_is_free(db)
    with db.unit_of_work(write=False) as s:  # readers never take a turn
        s.execute(text("SELECT count(*) FROM t")).scalar_one()
        assert _lock_is_free(db)


@pytest.mark.nodb
def test_a_failed_transaction_gives_its_turn_back(db):
    with pytest.raises(RuntimeError):
        with db.unit_of_work() as s:
            s.execute(text("INSERT INTO t VALUES (1, 'rolled back')"))
            raise RuntimeError("boom")
    assert _lock_is_free(db)
    writer_gate(db.engine).timeout_s = 1.0  # a leaked turn would make this wait out and fail
    with db.unit_of_work() as s:
        s.execute(text("INSERT INTO t VALUES (2, 'after')"))
    with db.unit_of_work(write=False) as s:
        assert s.execute(text("SELECT who FROM t")).scalars().all() == ["after"]


CHILD = """
import sys, time
from sqlalchemy import text
from app.db import Database
db = Database(sys.argv[1])
print("ready", flush=True)
with db.unit_of_work() as s:
    s.execute(text("INSERT INTO t VALUES (2, 'child')"))  # BEGIN IMMEDIATE: waits for the turn
    print("inserted", flush=True)
db.dispose()
print("done", flush=True)
"""


@pytest.mark.nodb
def test_another_process_waits_for_the_turn_and_then_writes(db, tmp_path):
    child = None
    with db.unit_of_work() as s:
        s.execute(text("INSERT INTO t VALUES (1, 'parent')"))
        child = subprocess.Popen(
            [sys.executable, "-c", CHILD, db.url], stdout=subprocess.PIPE, text=True, cwd=os.getcwd()
        )
        assert child.stdout.readline().strip() == "ready"
        lines: list[str] = []
        reader = threading.Thread(target=lambda: lines.extend(child.stdout), daemon=True)
        reader.start()
        time.sleep(0.5)
        assert lines == []  # the child waits for its turn while our transaction is open
    assert child.wait(timeout=30) == 0
    reader.join(timeout=5)
    assert [x.strip() for x in lines] == ["inserted", "done"]
    with db.unit_of_work(write=False) as s:
        assert s.execute(text("SELECT who FROM t ORDER BY rowid")).scalars().all() == ["parent", "child"]


@pytest.mark.nodb
def test_a_writer_that_cannot_get_a_turn_is_told_busy_and_stores_nothing(db):
    writer_gate(db.engine).timeout_s = 0.2
    holding, release = threading.Event(), threading.Event()

    def holder():
        with db.unit_of_work() as s:
            s.execute(text("INSERT INTO t VALUES (1, 'holder')"))
            holding.set()
            release.wait(10)

    th = threading.Thread(target=holder)
    th.start()
    try:
        assert holding.wait(10)
        with pytest.raises(ServiceBusy, match="nothing was stored"):
            with db.unit_of_work() as s:
                s.execute(text("INSERT INTO t VALUES (2, 'too late')"))
    finally:
        release.set()
        th.join(10)
    with db.unit_of_work(write=False) as s:
        assert s.execute(text("SELECT who FROM t")).scalars().all() == ["holder"]


HOLDER = """
import sys, time
from sqlalchemy import text
from app.db import Database
db = Database(sys.argv[1])
with db.unit_of_work() as s:
    s.execute(text("INSERT INTO t VALUES (9, 'other process')"))
    print("holding", flush=True)
    sys.stdin.readline()  # hold the turn until told
db.dispose()
"""


@pytest.mark.nodb
def test_a_writer_behind_another_process_is_told_busy_after_the_timeout(db):
    # a CLI import or a stopped process holds the turn: the write must not wait forever
    # (it would commit after its client gave up), but give up at the busy timeout
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLDER, db.url], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout.readline().strip() == "holding"
        writer_gate(db.engine).timeout_s = 0.5
        t0 = time.monotonic()
        with pytest.raises(ServiceBusy, match="no write turn within 0.5 s; nothing was stored"):
            with db.unit_of_work() as s:
                s.execute(text("INSERT INTO t VALUES (1, 'too late')"))
        waited = time.monotonic() - t0
        assert waited >= 0.5
        assert waited < 5.0  # not blocked until the holder ends
        assert _lock_is_free(db) is False  # still the other process's turn
        # the gate is usable again at once: the next writer gets its turn when the holder ends
        done = threading.Event()

        def write() -> None:
            writer_gate(db.engine).timeout_s = 30
            with db.unit_of_work() as s:
                s.execute(text("INSERT INTO t VALUES (2, 'after')"))
            done.set()

        th = threading.Thread(target=write)
        th.start()
        time.sleep(0.2)
        assert not done.is_set()
        holder.stdin.write("\n")
        holder.stdin.flush()
        th.join(30)
        assert done.is_set()
    finally:
        holder.kill()
        holder.wait(10)
    with db.unit_of_work(write=False) as s:
        assert s.execute(text("SELECT who FROM t ORDER BY rowid")).scalars().all() == ["other process", "after"]


def test_busy_database_is_a_503_with_retry_after(api, database):
    gate = writer_gate(database.engine)
    if gate is None:
        pytest.skip("PostgreSQL has row locks, not one writer at a time")
    gate.timeout_s = 0.2
    gate.acquire()  # another writer holds the turn
    try:
        r = api.post("/api/v1/subjects", json={"code": "BUSY1"})
    finally:
        gate.release()
    assert r.status_code == 503
    assert r.headers["retry-after"] == "1"
    assert r.json()["code"] == "busy"
    assert "BUSY1" not in {s["code"] for s in api.get("/api/v1/subjects").json()}


WORKER = """
import gc
from numba.core.registry import CPUDispatcher
import sim_backend.kernel as k
from app.lifespan import prepare_worker as _prepare_worker
_prepare_worker()
print(gc.get_freeze_count(), sorted(n for n, f in vars(k).items() if isinstance(f, CPUDispatcher) and f.signatures))
"""


@pytest.mark.nodb
def test_a_served_worker_loads_the_kernels_and_freezes_its_start_up_objects():
    out = subprocess.run([sys.executable, "-c", WORKER], capture_output=True, text=True, timeout=120, check=True)
    frozen, loaded = out.stdout.split(" ", 1)
    assert int(frozen) > 10_000
    for kernel in ("controller_sample", "servo_advance", "subject_force", "trial_metrics_kernel"):
        assert kernel in loaded
