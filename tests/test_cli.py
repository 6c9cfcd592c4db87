"""The `assistlab` command line, run as a user would (a subprocess per call)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest


def run_cli(args, env, stdin=None):
    return subprocess.run(
        [sys.executable, "-m", "app.cli", *args], input=stdin, capture_output=True, text=True, env=env, timeout=300
    )


@pytest.fixture
def env(database_url, tmp_path):
    e = dict(os.environ)
    e.update(
        ASSISTLAB_DATABASE_URL=database_url, ASSISTLAB_DATA_DIR=str(tmp_path / "data"), ASSISTLAB_ENVIRONMENT="test"
    )
    return e


def test_create_user_token_and_use_it(env, app):
    r = run_cli(["create-user", "carol", "--role", "admin", "--password-stdin"], env, stdin="a long password\n")
    assert r.returncode == 0, r.stderr
    assert "created admin carol" in r.stdout
    r = run_cli(["create-token", "carol"], env)
    assert r.returncode == 0, r.stderr
    token = r.stdout.strip()
    from fastapi.testclient import TestClient

    with TestClient(app) as c:
        me = c.get("/api/v1/auth/me", headers={"Authorization": f"Bearer {token}"})
        assert me.status_code == 200 and me.json()["role"] == "admin"


def test_cli_errors_go_to_stderr_with_nonzero_exit(env):
    r = run_cli(["create-user", "dave", "--password-stdin"], env, stdin="short\n")
    assert r.returncode != 0 and "password must be at least 8 characters" in r.stderr and "Traceback" not in r.stderr
    run_cli(["create-user", "dave", "--password-stdin"], env, stdin="long enough pw\n")
    r = run_cli(["create-user", "dave", "--password-stdin"], env, stdin="long enough pw\n")
    assert r.returncode != 0 and "already exists" in r.stderr
    r = run_cli(["create-token", "nobody"], env)
    assert r.returncode != 0 and "nobody" in r.stderr
    r = run_cli(["create-user", "erin"], env)
    assert r.returncode != 0 and "--password-stdin" in r.stderr


def test_audit_verify_reports_tampering(env, database):
    from sqlalchemy import text

    run_cli(["create-user", "frank", "--password-stdin"], env, stdin="long enough pw\n")
    run_cli(["create-token", "frank"], env)
    r = run_cli(["audit", "verify"], env)
    assert r.returncode == 0 and "audit chain ok: 2 events" in r.stdout
    with database.engine.begin() as conn:
        conn.execute(text("UPDATE audit_events SET action = 'forged' WHERE id = 1"))
    r = run_cli(["audit", "verify"], env)
    # SQLite seals at once (event 1); PostgreSQL's events wait for a server's sealer
    assert r.returncode == 1 and ("BROKEN at event 1" in r.stderr or "unsealed event id 1" in r.stderr), r.stderr


def test_migrate_on_a_new_database(tmp_path):
    env = dict(os.environ, ASSISTLAB_DATABASE_URL=f"sqlite:///{tmp_path / 'new.db'}", ASSISTLAB_DATA_DIR=str(tmp_path))
    r = run_cli(["migrate"], env)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "new.db").exists()


def test_unmigrated_database_error_is_clear(tmp_path):
    env = dict(
        os.environ, ASSISTLAB_DATABASE_URL=f"sqlite:///{tmp_path / 'empty.db'}", ASSISTLAB_DATA_DIR=str(tmp_path)
    )
    r = run_cli(["create-token", "x"], env)
    assert r.returncode != 0 and "assistlab migrate" in r.stderr and "Traceback" not in r.stderr


def test_demo_seed_is_idempotent(env, database):
    from sqlalchemy import func, select

    from app.responses.models import Response
    from app.sessions.models import ExperimentSession

    r = run_cli(["demo", "--subjects", "1"], env)
    assert r.returncode == 0, r.stderr
    assert "Experimenter login: experimenter / " in r.stdout
    password = r.stdout.split("Experimenter login: experimenter / ")[1].split()[0]
    with database.unit_of_work(write=False) as db:
        sessions = db.scalars(select(ExperimentSession)).all()
        n_responses = db.scalar(select(func.count()).select_from(Response))
    assert len(sessions) == 1 and sessions[0].status == "complete" and n_responses >= 36 * 2
    r = run_cli(["demo", "--subjects", "1"], env)
    assert r.returncode == 0 and f"experimenter / {password}" in r.stdout
    with database.unit_of_work(write=False) as db:
        assert db.scalar(select(func.count()).select_from(Response)) == n_responses
    r = run_cli(["audit", "verify"], env)
    assert r.returncode == 0


def test_serve_refuses_known_default_secret_in_production(tmp_path):
    env = dict(
        os.environ,
        ASSISTLAB_DATABASE_URL=f"sqlite:///{tmp_path / 'x.db'}",
        ASSISTLAB_DATA_DIR=str(tmp_path),
        ASSISTLAB_ENVIRONMENT="production",
        ASSISTLAB_SECRET_KEY="changeme",
    )
    r = run_cli(["serve", "--port", "1"], env)
    assert r.returncode == 2 and "known default" in r.stderr


def test_dry_run_then_analyze_json_lists_the_psychometric_rows(env, database):
    import json

    from app.experiments import service as experiments
    from app.experiments.schemas import ExperimentCreate
    from tests.sessions.helpers import adaptive_protocol

    with database.unit_of_work() as db:
        experiments.create_experiment(
            db, ExperimentCreate(name="jnd", protocol=adaptive_protocol("limits", duration_s=0.2)), actor="test"
        )
    r = run_cli(["dry-run", "jnd", "--subjects", "2"], env)
    assert r.returncode == 0, r.stderr
    assert r.stdout.count(" complete, ") == 2 and "assistlab analyze" in r.stdout
    r = run_cli(["analyze", "jnd", "--json"], env)
    assert r.returncode == 0, r.stderr
    psy = json.loads(r.stdout)["psychometrics"]
    assert psy["method"] == "method_of_limits" and psy["comparison"] == "reference"
    assert len(psy["rows"]) == 2  # 2 subjects × 1 condition
    row = psy["rows"][0]
    expected = {"subject", "condition", "method", "pse", "jnd", "weber", "pse_ci", "jnd_ci", "lapse", "status"}
    assert expected <= set(row) and row["n_trials"] >= 2
    assert [s["n_subjects"] for s in psy["summary"]] == [2]
    r = run_cli(["dry-run", "jnd", "--subjects", "0"], env)
    assert r.returncode == 2 and "--subjects" in r.stderr
