"""An adaptive experiment's analysis and exports: psychometric rows, track columns, PSE recovery."""

from __future__ import annotations

import csv
import io
import json
import math
import zipfile

import pytest

from app.dryruns.service import create_dry_runs, dry_run_session
from app.exports.importer import import_text
from app.exports.records import resolve_experiment
from app.reports.render import render_report
from app.reports.service import analyze
from tests.sessions.helpers import adaptive_protocol

# The virtual subject's perceived weight is proportional to m2 (docs/sim_backend.md), so the
# m2 of a (0.5 kg, m2) comparison that feels as heavy as the standard (0.5, 0.03) is 0.03 kg;
# its JND is 0.03 · (exp(0.6745 · 0.10) − 1) (Weber fraction 0.10, app.dryruns.service.observer_of).
OBSERVER_PSE = 0.03
OBSERVER_JND = 0.03 * math.expm1(0.6744897501960817 * 0.10)


def _experiment(api, doc, name="adaptive"):
    r = api.post("/api/v1/experiments", json={"name": name, "protocol": doc})
    assert r.status_code == 201, r.text
    return r.json()["id"]


def _dry_run(database, experiment_id, subjects):
    with database.unit_of_work() as db:
        ids = [s.id for s in create_dry_runs(db, experiment_id, subjects, actor="test")]
    for session_id in ids:
        dry_run_session(database, session_id)
    return ids


@pytest.fixture
def staircase_study(api, database):
    """Two virtual subjects through 25 %/75 % weighted staircases on rendered comparisons
    (one condition, the preset's tracks; order seed 7)."""
    track = {"step_changes": [{"reversals": 4, "factor": 0.5}], "max_trials": 50, "max_reversals": 12}
    doc = adaptive_protocol("interleaved", duration_s=0.3)
    doc["instruments"]["staircase"]["tracks"] = [
        {"name": "p25", "start_kg": 0.045, "step_up": 0.1, "step_down": 0.3, **track, "threshold_reversals": 8},
        {"name": "p75", "start_kg": 0.02, "step_up": 0.3, "step_down": 0.1, **track, "threshold_reversals": 8},
    ]
    experiment_id = _experiment(api, doc)
    _dry_run(database, experiment_id, 2)
    return experiment_id


def test_the_fitted_pse_of_a_dry_run_is_within_one_jnd_of_the_observers(database, staircase_study):
    with database.unit_of_work(write=False) as db:
        result = analyze(db, resolve_experiment(db, staircase_study)).as_json()
    psy = result["psychometrics"]
    assert psy["method"] == "staircase" and psy["comparison"] == "rendered"
    assert len(psy["rows"]) == 2
    for row in psy["rows"]:
        assert row["status"] == "ok" and row["finished"], row["notes"]
        # Tolerance: ±1 JND of the observer's PSE (the pooled fit's error SD is about
        # 0.35 JND over 200 simulated subjects, docs/protocols.md), for both estimates.
        assert abs(row["pse"] - OBSERVER_PSE) <= OBSERVER_JND, (row["pse"], OBSERVER_JND)
        assert abs(row["pse_reversals"] - OBSERVER_PSE) <= OBSERVER_JND
        low, high = row["pse_ci"]
        assert low < row["pse"] < high
        assert row["jnd"] > 0 and row["jnd_ci"][0] < row["jnd"]
        assert set(row["track_thresholds"]) == {"p25", "p75"}
        assert row["track_thresholds"]["p25"] < row["track_thresholds"]["p75"]
        assert row["order_bias"]["status"] in ("ok", "flat", "separated", "not_converged", "extrapolated")
        assert row["order_bias"]["n_comparison_first"] + row["order_bias"]["n_comparison_second"] == row["n_trials"]
        reversals = [t for t in row["trials"] if t["reversal"]]
        assert len(reversals) >= 16  # 12 per track by the stop rule; the last may come with the last answer
    summary = psy["summary"][0]
    assert summary["n_subjects"] == 2 and summary["n_ok"] == 2
    assert result["experiment"]["attempts"]["skipped"] > 0  # the runs stopped before their 100 slots


def test_the_report_draws_each_track_and_fitted_function(database, staircase_study):
    with database.unit_of_work(write=False) as db:
        html = render_report(db, resolve_experiment(db, staircase_study))
    assert 'id="psychometrics"' in html
    section = html[html.index('id="psychometrics"') :]
    assert section.count("<svg") >= 2  # a figure per subject × condition
    assert "PSE" in section and "JND" in section and "order bias" in section.lower()


def test_long_wide_and_bids_carry_level_track_and_interval(api, database, staircase_study):
    long = api.get(f"/api/v1/experiments/{staircase_study}/export?format=long")
    assert long.status_code == 200
    rows = list(csv.DictReader(io.StringIO(long.text)))
    levels = [r for r in rows if r["measure"] == "comparison_kg"]
    assert levels and {r["criterion"] for r in levels} == {"p25", "p75"}
    intervals = {r["value"] for r in rows if r["measure"] == "comparison_interval"}
    assert intervals == {"1", "2"}
    assert {r["value"] for r in rows if r["measure"] == "comparison_heavier"} <= {"0", "1"}
    pse = [r for r in rows if r["measure"] == "pse_kg"]
    assert len(pse) == 2 and all(r["trial"] == "" and r["criterion"] == "ok" for r in pse)

    wide = api.get(f"/api/v1/experiments/{staircase_study}/export?format=wide")
    header, *subjects = list(csv.reader(io.StringIO(wide.text)))
    pse_column = next(i for i, name in enumerate(header) if name.startswith("pse_kg__"))
    assert all(abs(float(s[pse_column]) - OBSERVER_PSE) <= OBSERVER_JND for s in subjects)

    bids = api.get(f"/api/v1/experiments/{staircase_study}/export?format=bids")
    zf = zipfile.ZipFile(io.BytesIO(bids.content))
    tsv = next(n for n in zf.namelist() if n.endswith("_beh.tsv"))
    table = list(csv.DictReader(io.StringIO(zf.read(tsv).decode()), delimiter="\t"))
    assert {"track", "comparison_kg", "comparison_interval", "interval_judgement", "comparison_heavier"} <= set(
        table[0]
    )
    assert {r["method"] for r in table} == {"staircase"}
    assert {r["interval_judgement"] for r in table} <= {"first", "second"}
    sidecar = json.loads(zf.read(tsv.replace(".tsv", ".json")))
    assert sidecar["comparison_kg"]["Units"] == "kg"


def test_long_round_trip_keeps_level_track_and_interval(api, database, staircase_study):
    """export long → import into an experiment of the same protocol → export long: the same rows
    (the adaptive level, track and interval of each trial, the answers, the replayed fits),
    but for the stimulus-fidelity rows: an imported trial has no samples to check."""
    first = api.get(f"/api/v1/experiments/{staircase_study}/export?format=long").text
    doc = api.get(f"/api/v1/experiments/{staircase_study}").json()["protocol"]
    copy = _experiment(api, doc, name="adaptive-copy")
    result = import_text(database, "adaptive-copy", first, create=False, actor="test")
    assert result.sessions == 2 and result.trials > 0 and not result.subjects_created
    again = api.get(f"/api/v1/experiments/{copy}/export?format=long").text
    rows = list(csv.DictReader(io.StringIO(first)))
    assert {r["measure"] for r in rows} >= {"comparison_kg", "comparison_interval", "interval_judgement", "pse_kg"}
    checked = "".join(line for line in first.splitlines(keepends=True) if ",fidelity_" not in line)
    assert checked != first and ",fidelity_" not in again
    assert again == checked.replace("\nadaptive,", "\nadaptive-copy,")
