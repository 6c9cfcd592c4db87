"""The analyze, report, export and import commands (in-process, plus one real subprocess)."""

from __future__ import annotations

import json
import os
import subprocess
import sys


def test_analyze_report_export_import(cli, study, tmp_path, capsys):
    assert cli(["analyze", "Study", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["summaries"] and out["anovas"] and out["experiment"]["name"] == "Study"
    assert cli(["report", str(study), "--out", str(tmp_path / "r.html")]) == 0
    assert "Table 2" in (tmp_path / "r.html").read_text()
    assert cli(["export", "Study", "--format", "long", "--out", str(tmp_path / "l.csv")]) == 0
    assert "[" not in capsys.readouterr().err  # not a terminal: no progress bar
    bad = tmp_path / "bad.csv"
    bad.write_text(
        (tmp_path / "l.csv")
        .read_text()
        .replace(",peak_load_force,,3.35,", ",peak_load_force,,x,", 1)
        .replace("Study,", "Other,")
    )
    assert cli(["import", "Other", str(bad), "--create"]) == 1
    err = capsys.readouterr().err
    assert "column value: must be a number" in err and "nothing was imported" in err
    assert cli(["analyze", "Other"]) == 1 and "not found" in capsys.readouterr().err
    good = tmp_path / "good.csv"
    good.write_text((tmp_path / "l.csv").read_text().replace("Study,", "Other,"))
    assert cli(["import", "Other", str(good), "--create"]) == 0  # existing subjects, a new experiment
    assert "imported into 'Other'" in capsys.readouterr().out
    assert cli(["export", "Other", "--format", "long", "--out", str(tmp_path / "o.csv")]) == 0
    assert (tmp_path / "o.csv").read_text() == good.read_text()


def test_the_installed_command_exports_to_stdout(database_url, study, tmp_path):
    env = dict(
        os.environ,
        ASSISTLAB_DATABASE_URL=database_url,
        ASSISTLAB_DATA_DIR=str(tmp_path / "data"),
        ASSISTLAB_ENVIRONMENT="test",
    )
    r = subprocess.run(
        [sys.executable, "-m", "app.cli", "export", "Study", "--format", "long", "--out", "-"],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("experiment,subject,session,trial,attempt,") and r.stderr == ""


def test_a_reader_that_goes_away_gets_no_traceback(database_url, study, tmp_path):
    env = dict(
        os.environ,
        ASSISTLAB_DATABASE_URL=database_url,
        ASSISTLAB_DATA_DIR=str(tmp_path / "data"),
        ASSISTLAB_ENVIRONMENT="test",
    )
    # `assistlab analyze Study --json | head -0`: the reader closes the pipe before any output
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "analyze", "Study", "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
    )
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=300) == 1
    assert "Traceback" not in err and "BrokenPipe" not in err and "Exception ignored" not in err, err
