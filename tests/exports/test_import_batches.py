"""`assistlab import` stores in bounded write transactions, one logical import: a live session
keeps answering meanwhile, and an import that fails or dies leaves nothing visible."""

from __future__ import annotations

import subprocess
import sys
import threading

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from app.audit.models import AuditEvent
from app.config import Settings
from app.db import Database
from app.experiments.models import Experiment
from app.exports import importer
from app.exports.models import ImportStaging
from app.main import create_app
from app.responses.models import Response
from app.sessions.models import ExperimentSession, Trial
from app.subjects.models import Subject
from tests.conftest import make_user
from tests.sessions.helpers import current, make_session, run

HEADER = "subject,m1_kg,m2_kg,size,measure,value,trial\n"


def _file(subjects: int, trials: int, *, bad_subject: int | None = None) -> list[str]:
    lines = [HEADER]
    for s in range(subjects):
        for t in range(1, trials + 1):
            score = 9 if (s == bad_subject and t == trials) else (s + t) % 5 - 2  # 9 is off the scale
            lines.append(f"P{s:04d},0.5,0.03,large,maneuverability,{score},{t}\n")
            lines.append(f"P{s:04d},0.5,0.03,large,peak_load_force,{2 + t / 10},{t}\n")
    return lines


def _counts(database):
    with database.unit_of_work(write=False) as db:
        return tuple(
            db.scalar(select(func.count()).select_from(m))
            for m in (Experiment, Subject, ExperimentSession, Trial, Response, ImportStaging)
        )


def test_batches_are_separate_write_transactions_and_the_import_lands_whole(database):
    from tests.support.writes import watching_writes

    with watching_writes(database.engine) as watch:
        result = importer.import_long(
            database, "Imported", lambda: iter(_file(30, 20)), create=True, actor="cli", batch_rows=200
        )
    assert (result.sessions, result.trials, result.responses) == (30, 600, 600)
    # 1200 trials and answers, about 200 a batch: six or more batches, plus the start and the publish
    assert watch.begun >= 8
    with database.unit_of_work(write=False) as db:
        names = list(db.scalars(select(Experiment.name)))
        assert names == ["Imported"]  # the holding experiment is gone
        assert db.scalar(select(func.count()).select_from(ImportStaging)) == 0
        actions = set(db.scalars(select(AuditEvent.action)))
    assert {"session.import", "response.import", "experiment.import", "subject.create"} <= actions


def test_a_row_failing_after_stored_batches_leaves_nothing(database):
    before = _counts(database)
    with pytest.raises(importer.ImportRejected) as err:
        importer.import_long(
            database,
            "Imported",
            lambda: iter(_file(30, 20, bad_subject=25)),
            create=True,
            actor="cli",
            batch_rows=100,
        )
    assert err.value.problems[0].column == "value"
    assert _counts(database) == before  # batches of subjects 0-24 were staged, then discarded


def test_an_import_that_died_is_discarded_by_the_next(database, monkeypatch):
    lines = _file(10, 10)
    monkeypatch.setattr(importer._Import, "store", _store_then_die(importer._Import.store))
    monkeypatch.setattr(importer, "discard_import", lambda *a, **k: False)
    with pytest.raises(SystemExit):
        importer.import_long(database, "Imported", lambda: iter(lines), create=True, actor="cli", batch_rows=40)
    monkeypatch.undo()
    with database.unit_of_work(write=False) as db:
        assert "Imported" not in set(db.scalars(select(Experiment.name)))  # staged, never visible
        assert db.scalar(select(func.count()).select_from(ExperimentSession)) > 0
    _as_if_its_process_had_ended(database)
    result = importer.import_long(database, "Imported", lambda: iter(lines), create=True, actor="cli")
    assert result.sessions == 10 and sorted(result.subjects_created) == [f"P{s:04d}" for s in range(10)]
    with database.unit_of_work(write=False) as db:
        assert db.scalar(select(func.count()).select_from(ExperimentSession)) == 10
        assert db.scalar(select(func.count()).select_from(ImportStaging)) == 0
        assert "experiment.import_discarded" in set(db.scalars(select(AuditEvent.action)))


def _as_if_its_process_had_ended(database):
    """Give the staging row the pid of a process that has ended."""
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    with database.unit_of_work() as db:
        db.scalars(select(ImportStaging)).one().pid = int(dead.stdout)


def test_a_server_start_discards_an_import_that_died(database, app, monkeypatch):
    before = _counts(database)
    monkeypatch.setattr(importer._Import, "store", _store_then_die(importer._Import.store))
    monkeypatch.setattr(importer, "discard_import", lambda *a, **k: False)
    with pytest.raises(SystemExit):
        importer.import_long(database, "Imported", lambda: iter(_file(10, 10)), create=True, actor="cli", batch_rows=40)
    monkeypatch.undo()
    assert _counts(database) != before
    _as_if_its_process_had_ended(database)
    with TestClient(app):
        pass
    assert _counts(database) == before


def _store_then_die(real_store):
    calls = {"n": 0}

    def store(self, blocks):
        real_store(self, blocks)
        calls["n"] += 1
        if calls["n"] == 2:
            raise SystemExit("killed")  # as if the process ended here, before it could clean up

    return store


@pytest.fixture
def short_busy_app(database_url, tmp_path):
    """An app whose writers wait at most 3 s for their turn: an import holding the turn for
    its whole store (thousands of rows) would make a live answer wait longer and get 503."""
    settings = Settings(
        database_url=database_url,
        environment="test",
        data_dir=tmp_path / "data",
        secret_key="test-secret-key-" + "x" * 40,
        busy_timeout_s=3,
    )
    database = Database(settings.database_url, busy_timeout_s=settings.busy_timeout_s)
    yield create_app(settings, database=database), database
    database.dispose()


def test_a_live_session_keeps_answering_during_a_large_import(short_busy_app):
    app, database = short_busy_app
    secret = make_user(database, "import-live", role="experimenter")
    with TestClient(app) as client:
        client.headers["Authorization"] = f"Bearer {secret}"
        session = make_session(client)
        _, trial = current(client, session["id"])
        run(client, trial["id"])
        lines = _file(400, 25)  # 20,000 rows: 10,000 trials and 10,000 answers
        outcome: dict = {}

        def do_import():
            try:
                outcome["result"] = importer.import_long(
                    database, "Imported", lambda: iter(lines), create=True, actor="cli", batch_rows=500
                )
            except BaseException as exc:  # noqa: BLE001 - reported by the test below
                outcome["error"] = exc

        worker = threading.Thread(target=do_import)
        worker.start()
        statuses = []
        answers = [{"kind": "maneuverability", "value": 1}] + [
            {"kind": "weight_judgement", "reference_kg": ref, "judgement": "lighter"}
            for ref in (0.1, 0.09, 0.08, 0.07, 0.06, 0.05, 0.04, 0.03, 0.02, 0.01)
        ]
        n = 0
        while worker.is_alive() or n < len(answers):
            # the trial's answers, then the same answers again (idempotent: each a write transaction)
            answer = answers[n % len(answers)]
            r = client.post(
                f"/api/v1/trials/{trial['id']}/responses",
                json=answer,
                headers={"Idempotency-Key": f"live-{n % len(answers)}"},
            )
            statuses.append(r.status_code)
            n += 1
        worker.join()
    assert "error" not in outcome, outcome.get("error")
    assert outcome["result"].trials == 10_000
    assert len(statuses) > len(answers)  # answers kept coming while the import ran
    assert set(statuses) <= {200, 201}, sorted(set(statuses))  # none was told busy (503)
    with database.unit_of_work(write=False) as db:
        stored = db.scalar(select(func.count()).select_from(Response).where(Response.trial_id == trial["id"]))
    assert stored == len(answers)
