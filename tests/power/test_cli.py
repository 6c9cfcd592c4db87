"""`assistlab power`, run as a user would: the JSON document, the text table, bad arguments."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from app.experiments import service as experiments
from app.experiments.schemas import ExperimentCreate
from tests.power.helpers import law_protocol


def run_cli(args, env):
    return subprocess.run(
        [sys.executable, "-m", "app.cli", "power", *args], capture_output=True, text=True, env=env, timeout=600
    )


@pytest.fixture
def env(database_url, tmp_path):
    e = dict(os.environ)
    e.update(
        ASSISTLAB_DATABASE_URL=database_url, ASSISTLAB_DATA_DIR=str(tmp_path / "data"), ASSISTLAB_ENVIRONMENT="test"
    )
    e.pop("ASSISTLAB_DASK_SCHEDULER", None)
    return e


def test_json_of_an_experiment_by_name(env, database):
    with database.unit_of_work() as db:
        body = ExperimentCreate(name="plan me", protocol=law_protocol().model_dump(mode="json"))
        experiments.create_experiment(db, body, actor="test", owner_id=None)
    r = run_cli(["plan me", "--subjects", "3,6", "--studies", "10", "--seed", "4", "--workers", "0", "--json"], env)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["seed"] == 4 and out["studies"] == 10
    assert {"tests", "seed", "studies"} <= set(out)
    first = out["tests"][0]
    assert {"name", "measure", "effect", "by_n"} <= set(first)
    assert [b["n"] for b in first["by_n"]] == [3, 6]
    assert {"n", "power", "ci", "studies"} <= set(first["by_n"][0])
    assert first["by_n"][0]["studies"] == 10 and 0 <= first["by_n"][0]["ci"][0] <= first["by_n"][0]["power"]
    # the same seed gives the same document
    again = run_cli(["plan me", "--subjects", "3,6", "--studies", "10", "--seed", "4", "--workers", "0", "--json"], env)
    assert json.loads(again.stdout) == out


def test_text_table_of_a_preset(env):
    r = run_cli(["rahman2011-exp2", "--subjects", "4", "--studies", "10", "--workers", "0"], env)
    assert r.returncode == 0, r.stderr
    assert "power at alpha 0.05 over 10 simulated studies per N" in r.stdout
    assert "Peak load force (N): paired t — 1.a vs m1=0.5, m2=0.03 (large)" in r.stdout
    assert "N=4: " in r.stdout


def test_json_of_the_staircase_preset_with_an_assumed_pse_shift(env):
    args = ["weight-jnd-staircase", "--subjects", "3", "--studies", "2", "--pse-shift", "0.05", "--workers", "0"]
    r = run_cli([*args, "--json"], env)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["pse_shift"] == 0.05
    assert {t["measure"] for t in out["tests"]} >= {"pse_kg", "jnd_kg"}
    assert any("an assumed PSE shift of +5% per mass set" in note for note in out["notes"])


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--subjects", "6,x"], "error: --subjects must be whole numbers separated by commas (got '6,x')"),
        (["--subjects", "1,10"], "error: --subjects must list sample sizes between 2 and 500 (got 1)"),
        (["--studies", "0"], "error: --studies must be >= 1"),
        (["--alpha", "0"], "error: --alpha must be > 0"),
        (["--workers", "-1"], "error: --workers must be >= 0"),
        (["--pse-shift", "-1"], "error: --pse-shift must be a relative change above -1 and at most 10 (got -1.0)"),
    ],
)
def test_bad_arguments_exit_non_zero_naming_the_option_and_the_rule(env, args, message):
    r = run_cli(["rahman2011-exp2", *args], env)
    assert r.returncode == 2
    assert message in r.stderr


def test_an_unknown_experiment_and_an_unreachable_scheduler(env):
    r = run_cli(["no such experiment"], env)
    assert r.returncode == 1 and "experiment 'no such experiment' not found" in r.stderr
    r = run_cli(["rahman2011-exp2", "--studies", "10", "--scheduler", "tcp://127.0.0.1:9"], env)
    assert r.returncode == 1 and "error: --scheduler: cannot reach the Dask scheduler at tcp://127.0.0.1:9" in r.stderr
