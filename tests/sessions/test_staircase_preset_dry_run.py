"""The staircase preset's dry run of 10 virtual subjects: a finite PSE with an interval everywhere."""

from __future__ import annotations

import math

from app.dryruns.service import create_dry_runs, dry_run_session
from app.exports.records import resolve_experiment
from app.protocols import get_preset
from app.reports.service import analyze

SUBJECTS = 10
SEED = 1  # the experiment seed: the sessions, their staircases and the observers' answers follow from it


def test_ten_virtual_subjects_of_the_staircase_preset_each_get_a_pse_with_an_interval_per_condition(api, database):
    # The preset with 0.5 s lifts instead of 5 s: a virtual observer answers from the
    # stimulus (its perceived-weight model), not from the lift's samples, so every answer,
    # level and fit is the preset's; the rig simulates a tenth of the samples.
    doc = get_preset("weight-jnd-staircase", seed=SEED).model_dump(mode="json")
    doc["trial_duration_s"] = 0.5
    r = api.post("/api/v1/experiments", json={"name": "jnd dry run", "protocol": doc})
    assert r.status_code == 201, r.text
    experiment_id = r.json()["id"]
    with database.unit_of_work() as db:
        ids = [s.id for s in create_dry_runs(db, experiment_id, SUBJECTS, actor="test")]
    for session_id in ids:
        dry_run_session(database, session_id)
    with database.unit_of_work(write=False) as db:
        psy = analyze(db, resolve_experiment(db, experiment_id)).as_json()["psychometrics"]
    rows = psy["rows"]
    conditions = {row["condition"] for row in rows}
    assert len(conditions) == 6  # 2 mass sets × 3 boxes
    assert len(rows) == SUBJECTS * len(conditions)
    assert len({row["subject"] for row in rows}) == SUBJECTS
    for row in rows:
        where = (row["subject"], row["condition"], row["notes"])
        # "separated": the answers switch between two levels (apart from lapses), so the
        # fit gives the PSE in that gap with its interval, but no JND
        assert row["status"] in ("ok", "separated") and row["finished"], where
        low, high = row["pse_ci"]
        assert all(math.isfinite(v) for v in (row["pse"], low, high)), where
        assert low < row["pse"] < high, where
