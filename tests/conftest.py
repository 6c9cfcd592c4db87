"""Shared fixtures: a fresh migrated database per test (SQLite, or PostgreSQL when
ASSISTLAB_TEST_DATABASE_URL is set), the app, and authenticated clients."""

from __future__ import annotations

import itertools
import os
import shutil
import time
import uuid
from pathlib import Path
from typing import TYPE_CHECKING

import pytest
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url

if TYPE_CHECKING:
    from fastapi import FastAPI

PG_URL = os.environ.get("ASSISTLAB_TEST_DATABASE_URL")
# One audit key for the test run: the CLI's subprocesses and this process sign the same chain.
os.environ.setdefault("ASSISTLAB_AUDIT_KEY", "test-audit-key-" + "k" * 40)
_counter = itertools.count()


def pytest_report_header(config):
    return f"database backend: {'postgresql' if PG_URL else 'sqlite'}"


@pytest.fixture(scope="session")
def _test_settings():
    from app.config import Settings

    return Settings(environment="test")


@pytest.fixture(autouse=True)
def _cheap_password_hashing(_test_settings):
    """Every test hashes with the test parameters (``environment="test"``), not only those
    that build an app: a test that hashes first would otherwise pick the production ones
    (64 MiB, t=3) for its process."""
    from app.accounts.security import configure_password_hashing

    configure_password_hashing(_test_settings)


@pytest.fixture(scope="session")
def _template(tmp_path_factory):
    """A migrated template database, built once per test run."""
    from app.migrate import upgrade

    if PG_URL:
        base = make_url(PG_URL)
        name = f"al_tmpl_{os.getpid()}_{uuid.uuid4().hex[:6]}"
        admin = create_engine(base.set(database="postgres"), isolation_level="AUTOCOMMIT")
        with admin.connect() as conn:
            conn.execute(text(f'CREATE DATABASE "{name}"'))
        upgrade(base.set(database=name).render_as_string(hide_password=False))
        yield ("pg", base, name, admin)
        with admin.connect() as conn:
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()
    else:
        path = tmp_path_factory.mktemp("template") / "template.db"
        upgrade(f"sqlite:///{path}")
        yield ("sqlite", path, None, None)


@pytest.fixture
def make_database_url(_template, tmp_path):
    """Factory of fresh, migrated databases for this test (dropped afterwards)."""
    kind, base, name, admin = _template
    created: list[str] = []

    def make() -> str:
        n = next(_counter)
        if kind == "sqlite":
            path = tmp_path / f"test-{n}.db"
            shutil.copyfile(base, path)
            return f"sqlite:///{path}"
        db_name = f"al_t_{os.getpid()}_{n}"
        with admin.connect() as conn:
            conn.execute(text(f'CREATE DATABASE "{db_name}" TEMPLATE "{name}"'))
        created.append(db_name)
        return base.set(database=db_name).render_as_string(hide_password=False)

    yield make
    for db_name in created:
        with admin.connect() as conn:
            conn.execute(text(f'DROP DATABASE IF EXISTS "{db_name}" WITH (FORCE)'))


@pytest.fixture
def database_url(make_database_url):
    """A fresh, migrated database for this test only."""
    return make_database_url()


@pytest.fixture
def settings(database_url, tmp_path):
    from app.config import Settings

    return Settings(
        database_url=database_url,
        environment="test",
        data_dir=tmp_path / "data",
        secret_key="test-secret-key-" + "x" * 40,
    )


@pytest.fixture
def database(settings):
    from app.db import Database

    db = Database(settings.database_url)
    yield db
    db.dispose()


# One app per process (by request body limit, which its middleware fixes), bound to each
# test's settings and fresh database: FastAPI resolves an app's routes on its first
# request, which costs more than most tests.
_APPS: dict[int, FastAPI] = {}


@pytest.fixture
def app(settings, database):
    from app.main import bind, create_app

    shared = _APPS.get(settings.max_body_bytes)
    if shared is None:
        shared = _APPS[settings.max_body_bytes] = create_app(settings, database=database)
    else:
        # a lifespan still running would hand this test's trials to the last test's database
        assert getattr(shared.state, "runner", None) is None, "the last test left its app's lifespan running"
        bind(shared, settings, database)
    return shared


@pytest.fixture
def client(app):
    from fastapi.testclient import TestClient

    with TestClient(app) as c:
        yield c


def make_user(database, username="alice", role="experimenter", password="correct horse battery"):
    from app.accounts import service

    with database.unit_of_work() as db:
        service.create_user(db, username, password, role, actor="test")
        _token, plaintext = service.create_api_token(db, username, name="test", actor="test")
    return plaintext


@pytest.fixture
def token(database):
    return make_user(database)


@pytest.fixture
def api(client, token):
    """The test client authenticated as an experimenter with an API token."""
    client.headers["Authorization"] = f"Bearer {token}"
    return client


def wait_for_trial(client, trial_id, *, timeout=30.0):
    """Poll a trial until its run has finished; returns its JSON."""
    deadline = time.monotonic() + timeout
    while True:
        body = client.get(f"/api/v1/trials/{trial_id}").json()
        if body["state"] != "running":
            return body
        if time.monotonic() > deadline:
            raise AssertionError(f"trial {trial_id} still running after {timeout} s")
        time.sleep(0.02)


@pytest.fixture
def cli(database_url, tmp_path, monkeypatch):
    """`assistlab` in-process (``app.cli.main``) on the test's database."""
    from app.cli import main
    from app.config import get_settings

    monkeypatch.setenv("ASSISTLAB_DATABASE_URL", database_url)
    monkeypatch.setenv("ASSISTLAB_DATA_DIR", str(tmp_path / "data"))
    monkeypatch.setenv("ASSISTLAB_ENVIRONMENT", "test")
    get_settings.cache_clear()
    yield main
    get_settings.cache_clear()


@pytest.fixture
def repo_root() -> Path:
    return Path(__file__).resolve().parent.parent


_PURE = ("sim_backend", "analysis", "protocols", "procedures")
# The slow groups (pyproject.toml's markers), by file: `make test-fast` leaves them out.
_GROUPS = {
    "browser": ("tests/browser/",),
    "crash": ("tests/reliability/test_crash_consistency.py",),
    "fuzz": (
        "tests/reliability/test_openapi_fuzz.py",
        "tests/reliability/test_trial_lifecycle_machine.py",
        "tests/responses/test_idempotency.py::test_random_submits_retries_and_duplicates",
    ),
    "load": ("tests/reliability/test_tablet_concurrency.py", "tests/reliability/test_burst.py"),
    # Each of these takes several CPU-seconds alone: whole-program subprocesses, long
    # simulations, simulated cohorts of studies, statistical checks over many datasets.
    "slow": (
        "tests/test_cli.py",
        "tests/exports/test_cli.py",
        "tests/security/test_served.py",
        "tests/protocols/test_schedule.py::test_seed_and_hash_stable_across_processes",
        "tests/protocols/test_schedule.py::test_random_permutations_uniform_small_n",
        "tests/protocols/test_schedule.py::test_random_position_uniform_exp1",
        "tests/analysis/test_docs.py::test_no_pandas_or_web_imports_at_runtime",
        "tests/analysis/test_interval_bias.py::test_recovers_the_observers_order_bias",
        "tests/analysis/test_interval_bias.py::test_recovers_the_bias_from_interleaved_staircases",
        "tests/analysis/test_psychometric.py::test_profile_intervals_cover_93_to_97_percent",
        "tests/analysis/test_tracks.py::test_both_estimates_recover_the_virtual_observer",
        "tests/analysis/test_confirmation.py::test_false_positive_rate_is_nominal",
        "tests/test_writer_gate.py::test_a_served_worker",
        "tests/test_writer_gate.py::test_another_process",
        "tests/test_writer_gate.py::test_a_writer_behind_another_process",
        "tests/reliability/test_lost_outcome.py",
        "tests/security/test_role_matrix.py::test_role_matrix",
        "tests/sim_backend/test_simulate.py::test_batch_metrics_equal_single_runs",
        "tests/sim_backend/test_batch_perf_equivalence.py",
        "tests/sim_backend/test_controller.py::test_python_stepping_reproduces_simulate",
        "tests/sim_backend/test_realtime.py",
        "tests/sim_backend/test_udp.py",
        "tests/sim_backend/test_fidelity_udp.py::test_a_clean_rig_is_never_flagged",
        "tests/reliability/test_rig_faults.py",
        "tests/procedures/test_convergence.py",
        "tests/power/test_cluster.py",
        "tests/power/test_theory.py",
        "tests/power/test_engine.py::test_power_of_a_large_effect_and_of_no_effect",
        "tests/power/test_engine.py::test_power_grows_with_n_and_intervals_narrow",
        "tests/power/test_api.py::test_a_run_goes_from_start_to_its_stored_result",
        "tests/power/test_cli.py",
        "tests/power/test_psychometric_power.py",
        "tests/sessions/test_staircase_preset_dry_run.py",
        "tests/exports/test_adaptive.py",
        "tests/sessions/test_optimize_dry_run.py",
    ),
    # Real-time loops that must keep 1 ms deadlines: `make test` runs them after the
    # parallel part, alone, so that another test cannot take their core.
    "serial": (
        "tests/sim_backend/test_realtime.py",
        "tests/sim_backend/test_udp.py",
        "tests/reliability/test_rig_faults.py",
        "tests/browser/test_dashboard.py::test_live_trace",
        "tests/reliability/test_burst.py",  # /healthz within 1 s: no other test on the cores
    ),
}


def pytest_collection_modifyitems(config, items):
    """Tests of the pure packages never touch a database: mark them so the PostgreSQL
    pass of CI (``-m 'not nodb'``) skips running them twice. Mark the slow groups."""
    root = Path(__file__).resolve().parent.parent
    for item in items:
        path = Path(str(item.fspath))
        parts = path.parts
        if "tests" in parts and parts[parts.index("tests") + 1] in _PURE:
            item.add_marker(pytest.mark.nodb)
        relative = path.relative_to(root).as_posix() if path.is_relative_to(root) else ""
        nodeid = relative + item.nodeid[item.nodeid.index("::") :] if "::" in item.nodeid else relative
        for marker, prefixes in _GROUPS.items():
            if nodeid.startswith(prefixes):
                item.add_marker(getattr(pytest.mark, marker))
