"""Every run is checked for stimulus fidelity: the record in the trial's JSON, the runner, the CLI, the analysis."""

from __future__ import annotations

import csv
import io
import json
import re
import zipfile

import pytest
from sqlalchemy import null, select, update

from app.audit.models import AuditEvent
from app.sessions.models import Trial
from tests.sessions.helpers import adaptive_protocol, answer_all, current, make_session, run, small_protocol

# A velocity tracking limit no rig meets (the simulated rig tracks to about 1 mm/s RMS).
TIGHT = {"tracking_rms": 1e-5}


def test_a_run_trial_has_its_fidelity_figures_in_its_json(api):
    s = make_session(api)
    _, trial = current(api, s["id"])
    assert trial["fidelity"] is None  # not run yet
    done = run(api, trial["id"])
    f = done["fidelity"]
    commanded = trial["condition"]["m1_kg"]
    # the simulated rig renders the model (the estimator's accuracy is sim_backend's test;
    # here: the figures are this run's, within the 10 % the check allows by default)
    assert f["commanded_m1_kg"] == pytest.approx(commanded)
    assert f["apparent_m1_kg"] == pytest.approx(commanded, rel=0.10)
    assert f["apparent_friction_n"] == pytest.approx(f["commanded_friction_n"], rel=0.10)
    assert abs(f["latency_ms"]) < 2.0 and f["late_samples"] == 0
    assert f["flagged"] is False and f["reasons"] == []
    listed = api.get(f"/api/v1/sessions/{s['id']}").json()["trials"]
    assert [t["fidelity"] for t in listed if t["id"] == trial["id"]] == [f]


def test_thresholds_in_the_protocol_flag_the_trial_and_are_left_out_while_default(api):
    s = make_session(api, protocol=small_protocol(fidelity=TIGHT))
    experiment = api.get(f"/api/v1/experiments/{s['experiment_id']}").json()
    assert experiment["protocol"]["fidelity"]["tracking_rms"] == 1e-5
    _, trial = current(api, s["id"])
    f = run(api, trial["id"])["fidelity"]
    assert f["flagged"] is True
    assert any("tracking error" in r and "over the limit" in r for r in f["reasons"]), f["reasons"]

    other = make_session(api, code="S02", name="F")
    assert "fidelity" not in api.get(f"/api/v1/experiments/{other['experiment_id']}").json()["protocol"]


def test_a_bad_threshold_is_refused_naming_field_and_rule(api):
    r = api.post("/api/v1/experiments", json={"name": "E", "protocol": small_protocol(fidelity={"latency_ms": 0})})
    assert r.status_code == 422
    assert "protocol.fidelity.latency_ms" in r.text and "> 0" in r.text


def test_a_rendered_comparison_checks_both_lifts(api):
    s = make_session(api, protocol=adaptive_protocol("interleaved"))
    _, trial = current(api, s["id"])
    f = run(api, trial["id"])["fidelity"]
    assert sorted(lift["role"] for lift in f["lifts"]) == ["comparison", "standard"]
    standard = next(lift for lift in f["lifts"] if lift["role"] == "standard")
    assert f["apparent_m1_kg"] == standard["apparent_m1_kg"]
    assert f["flagged"] is any(lift["flagged"] for lift in f["lifts"])


def _badges(html: str) -> list[tuple[str, str]]:
    return re.findall(r'class="badge fidelity-badge[^"]*" data-fidelity="(\w+)"\s+title="([^"]*)"', html)


def test_the_runner_shows_the_badge_the_summary_and_offers_the_re_run_with_the_reason(api):
    s = make_session(api, protocol=small_protocol(fidelity=TIGHT))
    _, trial = current(api, s["id"])
    run(api, trial["id"])
    page = api.get(f"/sessions/{s['id']}").text
    assert 'id="fidelity" data-flagged="true"' in page and 'id="fidelity-reasons"' in page
    answer_all(api, trial["id"])
    page = api.get(f"/sessions/{s['id']}").text
    badges = _badges(page)
    assert len(badges) == 1 and badges[0][0] == "flagged" and "tracking error" in badges[0][1]
    assert 'data-checked="1" data-flagged="1"' in page
    # the completed, flagged trial's re-run form is open with the check's reason in it
    assert re.search(r'<details class="panel" id="rerun-complete" open>', page)
    reason = re.search(r'id="rerun-reason"[^>]*value="([^"]*)"', page).group(1)
    assert reason.startswith("stimulus fidelity: ") and "tracking error" in reason
    r = api.post(f"/api/v1/trials/{trial['id']}/rerun", json={"reason": reason})
    assert r.status_code == 201, r.text


def test_an_unflagged_trial_shows_ok_and_no_prefilled_reason(api):
    s = make_session(api)
    _, trial = current(api, s["id"])
    run(api, trial["id"])
    answer_all(api, trial["id"])
    page = api.get(f"/sessions/{s['id']}").text
    assert [b[0] for b in _badges(page)] == ["ok"]
    assert 'data-checked="1" data-flagged="0"' in page
    assert re.search(r'id="rerun-reason"[^>]*value=""', page)


def _two_trials(api, **protocol):
    s = make_session(api, protocol=small_protocol(**protocol))
    ids = []
    for _ in range(2):
        _, t = current(api, s["id"])
        run(api, t["id"])
        answer_all(api, t["id"])
        ids.append(t["id"])
    return s, ids


def test_the_cli_fills_in_old_trials_and_recomputes_all_audited(api, database, cli, capsys):
    s, (first, second) = _two_trials(api)
    stored = api.get(f"/api/v1/trials/{first}").json()["fidelity"]
    with database.unit_of_work() as db:  # a trial stored before the check existed
        db.execute(update(Trial).where(Trial.id == first).values(fidelity=null()))
    assert api.get(f"/api/v1/trials/{first}").json()["fidelity"] is None

    assert cli(["fidelity", "E"]) == 0
    out = capsys.readouterr()
    assert "1 trial(s) checked and stored, 0 flagged" in out.err
    assert "flagged per session:" in out.out and "S01: 0 of 2 checked" in out.out
    again = api.get(f"/api/v1/trials/{first}").json()["fidelity"]
    assert again == stored  # recomputed from the stored samples: the same record

    assert cli(["fidelity", str(s["experiment_id"]), "--recompute", "--json"]) == 0
    out = capsys.readouterr()
    body = json.loads(out.out)
    assert "2 trial(s) checked and stored" in out.err
    assert [t["trial_id"] for t in body["trials"]] == [first, second]
    assert body["conditions"] and all(c["checked"] == 1 for c in body["conditions"].values())
    with database.unit_of_work(write=False) as db:
        events = db.scalars(select(AuditEvent).where(AuditEvent.action == "trial.fidelity")).all()
    assert [e.after["trials"] for e in events] == [
        [first],
        [first, second],
    ]


def test_exclude_flagged_leaves_the_flagged_trials_out_and_says_so(api, database, cli, capsys, tmp_path):
    s, (first, _second) = _two_trials(api)
    with database.unit_of_work() as db:  # the rig mis-rendered one trial
        trial = db.get(Trial, first)
        trial.fidelity = {**trial.fidelity, "flagged": True, "reasons": ["apparent m1 0.60 kg is 20 % above"]}
    eid = s["experiment_id"]
    full = api.get(f"/api/v1/experiments/{eid}/analysis").json()
    left = api.get(f"/api/v1/experiments/{eid}/analysis", params={"exclude_flagged": True}).json()
    assert full["experiment"]["attempts"]["analysed"] == 2 and full["experiment"]["attempts"]["flagged"] == 1
    assert left["experiment"]["attempts"]["analysed"] == 1
    assert left["n_observations"] < full["n_observations"]
    plf = [x for x in left["summaries"] if x["measure"] == "peak_load_force"]
    assert sum(x["n"] for x in plf) == 1

    report = api.get(f"/experiments/{eid}/report", params={"exclude_flagged": True}).text
    assert "1 trial flagged by the stimulus-fidelity check was left out." in report
    report = api.get(f"/experiments/{eid}/report").text
    assert "1 analysed trial was flagged by the stimulus-fidelity check and is included." in report

    assert cli(["analyze", "E", "--exclude-flagged", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["experiment"]["attempts"]["analysed"] == 1


def test_exports_carry_the_fidelity_figures(api):
    s, (first, _second) = _two_trials(api, fidelity=TIGHT)
    eid = s["experiment_id"]
    f = api.get(f"/api/v1/trials/{first}").json()["fidelity"]

    long = list(csv.DictReader(io.StringIO(api.get(f"/api/v1/experiments/{eid}/export?format=long").text)))
    rows = {r["measure"]: r for r in long if r["trial"] == "1"}
    assert float(rows["fidelity_apparent_m1_kg"]["value"]) == pytest.approx(f["apparent_m1_kg"])
    assert rows["fidelity_latency_ms"]["unit"] == "ms" and rows["fidelity_identifiable"]["value"] == "1"
    assert rows["fidelity_flagged"]["value"] == "1" and "tracking error" in rows["fidelity_flagged"]["criterion"]

    wide = list(csv.DictReader(io.StringIO(api.get(f"/api/v1/experiments/{eid}/export?format=wide").text)))
    flagged_columns = [k for k in wide[0] if k.startswith("fidelity_flagged__")]
    assert len(flagged_columns) == 2 and all(float(wide[0][k]) == 1.0 for k in flagged_columns)

    doc = api.get(f"/api/v1/experiments/{eid}/export?format=json").json()
    trial = next(t for t in doc["sessions"][0]["trials"] if t["id"] == first)
    assert trial["fidelity"] == {k: v for k, v in f.items() if k != "lifts"}

    bids = zipfile.ZipFile(io.BytesIO(api.get(f"/api/v1/experiments/{eid}/export?format=bids").content))
    sidecar = json.loads(bids.read("sub-S01/beh/sub-S01_task-E_beh.json"))
    assert sidecar["fidelity_latency_ms"]["Units"] == "ms" and "Levels" in sidecar["fidelity_flagged"]
    assert set(sidecar["fidelity_identifiable"]["Levels"]) == {"0", "1"}
    table = list(csv.DictReader(io.StringIO(bids.read("sub-S01/beh/sub-S01_task-E_beh.tsv").decode()), delimiter="\t"))
    assert table[0]["fidelity_flagged"] == "1" and "tracking error" in table[0]["fidelity_reasons"]


def test_a_trial_too_short_for_the_whole_push_says_so_and_is_not_flagged(api):
    # 1.4 s: the slider still speeds up when it ends; the fit cannot tell the inertia from the
    # resistance (docs/rig.md); the trial's record says so, the runner shows it ok
    s = make_session(api, protocol=small_protocol(trial_duration_s=1.4))
    _, trial = current(api, s["id"])
    f = run(api, trial["id"])["fidelity"]
    assert f["identifiable"] is False and f["apparent_m1_kg"] is None
    assert f["reasons"] == ["too little excitation to identify the rendered mass"]
    assert f["flagged"] is False and f["commanded_m1_kg"] == pytest.approx(0.5)
    assert abs(f["latency_ms"]) < 2.0  # the other figures are there
    page = api.get(f"/sessions/{s['id']}").text
    assert 'id="fidelity" data-flagged="false"' in page
    # the long export says so, and has no apparent figures for the trial
    answer_all(api, trial["id"])
    eid = s["experiment_id"]
    long = list(csv.DictReader(io.StringIO(api.get(f"/api/v1/experiments/{eid}/export?format=long").text)))
    rows = {r["measure"]: r for r in long if r["trial"] == "1"}
    assert rows["fidelity_identifiable"]["value"] == "0" and rows["fidelity_flagged"]["value"] == "0"
    assert "fidelity_apparent_m1_kg" not in rows and "fidelity_latency_ms" in rows
