"""An optimize experiment's analysis, report and exports, from a virtual dry run of two subjects."""

from __future__ import annotations

import csv
import io
import json
import re
import zipfile

import pytest

from app.dryruns.service import create_dry_runs, dry_run_session
from app.exports.records import resolve_experiment
from app.protocols import get_preset
from app.reports.render import render_report
from app.reports.service import analyze
from app.web.formatting import kg

BUDGET = 4


def _protocol():
    """The preset on one box size, a budget of 4 and 2 confirmation trials per arm: quick sessions."""
    doc = get_preset("rahman2011-optimize").model_dump(mode="json")
    doc["box_sizes"] = doc["box_sizes"][:1]
    doc["trial_duration_s"] = 1.5
    doc["optimize"].update(budget=BUDGET, initial=2)
    doc["optimize"]["confirmation"]["repetitions"] = 2
    return doc


@pytest.fixture
def optimize_study(api, database):
    r = api.post("/api/v1/experiments", json={"name": "optimize", "protocol": _protocol()})
    assert r.status_code == 201, r.text
    experiment_id = r.json()["id"]
    with database.unit_of_work() as db:
        ids = [s.id for s in create_dry_runs(db, experiment_id, 2, actor="test")]
    for session_id in ids:
        dry_run_session(database, session_id)
    return experiment_id


def test_the_analysis_lists_each_search_and_the_confirmation_test(database, optimize_study, cli, capsys):
    assert cli(["analyze", "optimize", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    block = result["optimization"]
    assert block["law"] == "constant" and block["parameters"] == {"m1": [0.3, 2.4], "m2": [0.01, 0.08]}
    assert len(block["searches"]) == 2
    for row in block["searches"]:
        assert row["n_search"] == BUDGET and row["n_confirmation"] == 4 and row["finished"]
        rec = row["recommended"]
        for name, (low, high) in rec["interval"].items():
            assert low <= rec["point"][name] <= high
        assert rec["predicted"] > 0 and rec["predicted_sd"] > 0  # the GP's mean may pass 1 a little
        assert [t["proposal"] for t in row["tried"]] == list(range(BUDGET))
        assert all(0.0 <= t["objective"] <= 1.0 for t in row["tried"])
        # the recommended arm ran the recommendation, the fixed arm the chapter's (1.0, 0.03)
        arms = sorted(t["arm"] for t in row["confirmation"])
        assert arms == ["fixed", "fixed", "recommended", "recommended"]
        assert all(t["point"] == rec["point"] for t in row["confirmation"] if t["arm"] == "recommended")
    (test,) = block["confirmation"]
    assert test["box"] == "large" and test["compare_with"] == "m1=1.0|m2=0.03"
    for measure in ("objective", "maneuverability"):
        result_ = test[measure]
        assert [s["n_recommended"] for s in result_["subjects"]] == [2, 2]
        t = result_["test"]
        assert t["n"] == 2 and t["df"] == 1
        assert t["mean_diff"] == pytest.approx(t["mean_a"] - t["mean_b"])
        # two pairs: a t test unless both differences are equal, and then a note says so
        assert (t["t"] is None) == any("no spread" in n for n in t["notes"])
    assert any("optimize trial(s)" in n for n in result["notes"])
    assert all(a["error"] is None or "optimize" not in a["name"] for a in result["anovas"])
    assert cli(["analyze", "optimize"]) == 0
    out = capsys.readouterr().out
    assert out.count(f"large: {BUDGET} search trials, recommended m1 = ") == 2
    assert "confirmation, large: objective recommended − m1=1.0|m2=0.03: " in out


def test_the_report_draws_each_search_and_states_the_confirmation_test(database, optimize_study):
    with database.unit_of_work(write=False) as db:
        experiment = resolve_experiment(db, optimize_study)
        html = render_report(db, experiment)
        block = analyze(db, experiment).optimization
    section = html[
        html.index('<section id="optimization">') : html.index("</section>", html.index('id="optimization"'))
    ]
    assert "Assist optimization" in section and "Table O1" in section and "Table O2" in section
    # the cohort's scatter and one surface per subject × box
    assert section.count("<svg") == 1 + len(block["searches"])
    for row in block["searches"]:
        m1 = row["recommended"]["point"]["m1"]
        assert f"m1 = {m1:.3g}" in section
    assert "fixed condition (1.00, 0.03)" in section
    assert "t(1) = " in section or "no t test" in section
    # the default trajectory is the first trial: the caption names the setting it ran, not the centre
    first = block["searches"][0]["tried"][0]["point"]
    assert f"trial 1 (attempt 1), ({kg(first['m1'])}, {kg(first['m2'])}), large box" in html
    assert "Design.</strong> 2 conditions" in html
    text = re.sub(r"<svg.*?</svg>", "", section, flags=re.S)
    assert re.search(r"\b(nan|inf)\b", text, flags=re.I) is None


def _rows(text):
    return list(csv.DictReader(io.StringIO(text)))


def test_the_exports_carry_each_trials_phase_proposal_arm_point_and_prediction(api, database, optimize_study):
    with database.unit_of_work(write=False) as db:
        block = analyze(db, resolve_experiment(db, optimize_study)).optimization
    long = _rows(api.get(f"/api/v1/experiments/{optimize_study}/export?format=long").text)
    by_trial: dict[tuple, dict] = {}
    for r in long:
        by_trial.setdefault((r["subject"], r["trial"]), {})[(r["measure"], r["criterion"])] = r
    for (subject, trial), cells in by_trial.items():
        if ("optimize_proposal", "search") in cells:
            row = cells[("optimize_proposal", "search")]
            # the trial's mass columns are the setting it ran, the point tried
            assert row["m1_kg"] == cells[("optimize_m1_kg", "")]["value"]
            assert row["m2_kg"] == cells[("optimize_m2_kg", "")]["value"]
            assert row["unit"] == "index"
            proposal = int(row["value"])
            assert (("optimize_predicted", "") in cells) == (proposal >= 2)  # a model from two counted trials on
        else:
            (arm,) = [c for m, c in cells if m == "optimize_arm"]
            assert cells[("optimize_arm", arm)]["value"] == ("1" if arm == "recommended" else "0")
            if arm == "fixed":
                assert (cells[("optimize_arm", arm)]["m1_kg"], cells[("optimize_arm", arm)]["m2_kg"]) == ("1.0", "0.03")
        assert 0.0 <= float(cells[("optimize_objective", "")]["value"]) <= 1.0
    proposals = sorted(int(r["value"]) for r in long if r["measure"] == "optimize_proposal")
    assert proposals == sorted(list(range(BUDGET)) * 2)

    wide = _rows(api.get(f"/api/v1/experiments/{optimize_study}/export?format=wide").text)
    for r, search in zip(wide, block["searches"]):
        assert r["subject"] == search["subject"]
        assert float(r["optimize_recommended_m1_kg__large"]) == pytest.approx(search["recommended"]["point"]["m1"])
        assert float(r["optimize_predicted__large"]) == pytest.approx(search["recommended"]["predicted"])
        assert r["optimize_n_search__large"] == str(BUDGET)
        assert 0.0 <= float(r["optimize_objective_fixed__large"]) <= 1.0
    assert not any(k.startswith("maneuverability__optimize") for k in wide[0])

    doc = json.loads(api.get(f"/api/v1/experiments/{optimize_study}/export?format=json").content)
    stimuli = [t["stimulus"] for t in doc["sessions"][0]["trials"]]
    assert [s["phase"] for s in stimuli] == ["search"] * BUDGET + ["confirm"] * 4
    assert {s["arm"] for s in stimuli[BUDGET:]} == {"recommended", "fixed"}
    assert all(set(s["point"]) == {"m1", "m2"} for s in stimuli[:BUDGET])

    with zipfile.ZipFile(io.BytesIO(api.get(f"/api/v1/experiments/{optimize_study}/export?format=bids").content)) as z:
        tsv = next(n for n in z.namelist() if n.endswith("_beh.tsv"))
        rows = list(csv.DictReader(io.StringIO(z.read(tsv).decode()), delimiter="\t"))
        sidecar = json.loads(z.read(tsv.replace(".tsv", ".json")))
    for column in ("optimize_phase", "optimize_proposal", "optimize_arm", "optimize_m1_kg", "optimize_predicted"):
        assert column in rows[0] and "Description" in sidecar[column]
    assert sidecar["optimize_m1_kg"]["Units"] == "kg"
    assert [r["optimize_phase"] for r in rows] == ["search"] * BUDGET + ["confirm"] * 4
    assert [r["optimize_proposal"] for r in rows[:BUDGET]] == [str(i) for i in range(BUDGET)]
    assert all(r["optimize_proposal"] == "n/a" and r["optimize_arm"] in ("recommended", "fixed") for r in rows[BUDGET:])


def test_before_any_trial_the_analysis_and_report_say_there_is_nothing_yet(api, database):
    r = api.post("/api/v1/experiments", json={"name": "optimize-empty", "protocol": _protocol()})
    experiment_id = r.json()["id"]
    with database.unit_of_work() as db:
        create_dry_runs(db, experiment_id, 1, actor="test")
    block = api.get(f"/api/v1/experiments/{experiment_id}/analysis").json()["optimization"]
    assert block["searches"] == [] and block["confirmation"] == []
    assert block["parameters"] == {"m1": [0.3, 2.4], "m2": [0.01, 0.08]} and block["budget"] == BUDGET
    html = api.get(f"/experiments/{experiment_id}/report").text
    assert "Assist optimization" in html and "No confirmation trials yet." in html
