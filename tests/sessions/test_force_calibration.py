"""The force calibration with a reference weight: the one check that sees a mis-scaled force sensor.

Through the API on the simulated rig, and through the real UDP path: the server's trial
runner drives `UdpRig` against `rig_emulator` (in a thread of this process, with the
sensor's offset and noise of a real rig), whose sensor is mis-scaled by ``force_scale``.
"""

from __future__ import annotations

import json
import re
import socket

import pytest
from sqlalchemy import select, update

from app.audit.models import AuditEvent
from app.sessions import calibration
from app.sessions.models import Trial
from app.sessions.rig import RigConfig
from app.sessions.runner import runner_of
from sim_backend import AssistParams
from sim_backend.force_calibration import ForceCalibrationResult
from sim_backend.rig_calibration import RigProfile
from sim_backend.rig_emulator import RigEmulator
from sim_backend.simulated_rig import SimulatedRig
from tests.sessions.helpers import answer_all, current, make_session, run, small_protocol

URL = "/api/v1/sessions/{}/force-calibrations"


def _calibrate(api, session_id, mass=0.5):
    r = api.post(URL.format(session_id), json={"reference_mass_kg": mass})
    assert r.status_code == 201, r.text
    return r.json()


def test_the_simulated_rig_calibrates_to_one_and_its_trials_carry_the_gain(api, database):
    s = make_session(api)
    cal = _calibrate(api, s["id"])
    assert cal["gain"] == pytest.approx(1.0, abs=1e-9) and cal["reference_mass_kg"] == 0.5
    assert cal["loaded_n"] == pytest.approx(0.5 * 9.80665) and cal["rig_mode"] == "sim"
    assert [c["id"] for c in api.get(URL.format(s["id"])).json()] == [cal["id"]]
    _, trial = current(api, s["id"])
    f = run(api, trial["id"])["fidelity"]
    assert f["force_gain"] == pytest.approx(1.0) and f["calibration_missing"] is False
    assert f["force_calibrated_at"] and f["flagged"] is False
    with database.unit_of_work(write=False) as db:
        event = db.scalars(select(AuditEvent).where(AuditEvent.action == "session.force_calibration")).one()
    assert event.entity_id == str(s["id"]) and event.after["gain"] == pytest.approx(1.0)


def test_without_a_calibration_the_trial_says_so_and_is_not_flagged_for_it(api):
    s = make_session(api)
    _, trial = current(api, s["id"])
    f = run(api, trial["id"])["fidelity"]
    assert f["calibration_missing"] is True and f["force_gain"] is None and f["flagged"] is False
    page = api.get(f"/sessions/{s['id']}").text
    assert 'id="calibration-summary" data-calibrated="false">force calibration missing' in page
    assert 'id="force-calibration" data-state="missing"' in page
    assert re.search(r'data-figure="force_gain">.*?not calibrated', page)


@pytest.mark.parametrize("bad", [-0.5, 0, 1e308, "heavy", None, True])
def test_a_bad_reference_mass_is_refused_naming_the_field(api, bad):
    s = make_session(api)
    r = api.post(URL.format(s["id"]), json={"reference_mass_kg": bad})
    assert r.status_code == 422, r.text
    assert "reference_mass_kg" in r.text
    assert api.get(URL.format(s["id"])).json() == []


def _off_gain(database, session_id, gain, *, actor="test"):
    """A calibration as a mis-scaled sensor gives it (the simulated rig's sensor reads true)."""
    with database.unit_of_work() as db:
        setup = calibration.CalibrationSetup(session_id, "udp", {})
        result = ForceCalibrationResult(0.5, gain, gain * 4.903325, 0.0, 0.05, 1000, 500)
        return calibration.record(db, setup, result, actor=actor).id


def test_the_first_calibration_holds_for_the_trials_before_it_a_later_one_only_after(api, database):
    s = make_session(api)
    _, first = current(api, s["id"])
    run(api, first["id"])
    answer_all(api, first["id"])
    _off_gain(database, s["id"], 0.8)
    # the gain is the sensor's: the session's first calibration applies to its trials so far
    f = api.get(f"/api/v1/trials/{first['id']}").json()["fidelity"]
    assert f["force_gain"] == pytest.approx(0.8) and f["flagged"] is True
    assert any(r.startswith("force gain 0.80 (calibrated ") and "off by 20 %" in r for r in f["reasons"]), f
    _off_gain(database, s["id"], 1.0)  # the rig profile fixed, calibrated again
    _, second = current(api, s["id"])
    g = run(api, second["id"])["fidelity"]
    assert g["force_gain"] == pytest.approx(1.0) and g["flagged"] is False
    # the earlier trial keeps the calibration taken before it
    assert api.get(f"/api/v1/trials/{first['id']}").json()["fidelity"]["force_gain"] == pytest.approx(0.8)
    page = api.get(f"/sessions/{s['id']}").text
    assert 'id="force-calibration" data-state="ok"' in page


def test_recompute_picks_the_calibration_up_and_the_report_and_exports_show_it(api, database, cli, capsys):
    s = make_session(api)
    other = api.post("/api/v1/subjects", json={"code": "S02", "consent": {"by": "test"}}).json()
    s2 = api.post(f"/api/v1/experiments/{s['experiment_id']}/sessions", json={"subject_id": other["id"]}).json()
    trials = []
    for session in (s, s2):
        _, t = current(api, session["id"])
        run(api, t["id"])
        answer_all(api, t["id"])
        trials.append(t["id"])
    _off_gain(database, s["id"], 1.25)
    assert cli(["fidelity", "E", "--recompute", "--json"]) == 0
    body = json.loads(capsys.readouterr().out)
    by_id = {t["trial_id"]: t["fidelity"] for t in body["trials"]}
    assert by_id[trials[0]]["force_gain"] == pytest.approx(1.25) and by_id[trials[0]]["flagged"] is True
    missing = by_id[trials[1]]
    assert missing["calibration_missing"] is True and missing["force_gain"] is None
    assert not any(r.startswith("force gain") for r in missing["reasons"])

    report = api.get(f"/experiments/{s['experiment_id']}/report").text
    counts = re.search(r'id="calibration-counts" data-uncalibrated="(\d+)">([^<]*)<', report)
    assert counts.group(1) == "1" and "1 of the 2 sessions has no force calibration" in counts.group(2)
    assert "S01 1.250 (off)" in report and "force gain 1.25" in report

    eid = s["experiment_id"]
    long = api.get(f"/api/v1/experiments/{eid}/export?format=long").text.splitlines()
    gains = [line for line in long if ",fidelity_force_gain," in line]
    assert len(gains) == 1 and "1.25" in gains[0]
    assert sum(",fidelity_calibration_missing," in line for line in long) == 2
    doc = api.get(f"/api/v1/experiments/{eid}/export?format=json").json()
    exported = {t["id"]: t["fidelity"] for sess in doc["sessions"] for t in sess["trials"]}
    assert exported[trials[0]]["force_gain"] == pytest.approx(1.25)


# --- through the real UDP path -----------------------------------------------------------


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture
def udp_rig(api):
    """The server's runner on a UDP rig; yields a function that starts an emulator on it."""
    port = _free_udp_port()
    runner = runner_of(api.app)
    before = runner.config
    runner.config = RigConfig(mode="udp", host="127.0.0.1", port=port)
    started: list[RigEmulator] = []

    def start(**world) -> RigEmulator:
        rig = SimulatedRig.from_spec({"subject_seed": 3}, AssistParams())
        emu = RigEmulator(rig, RigProfile(), port=port, sensor_offset_v=0.1, noise_v=0.005, **world).start()
        started.append(emu)
        return emu

    yield start
    for emu in started:
        emu.shutdown()
    runner.config = before


def _run_checked(api, trial_id, tries=6):
    """Run the trial; re-run it while it faults before a sample (a paced 1 kHz run on a
    loaded 2-core machine can lose the rig at its start), as an experimenter would."""
    for _ in range(tries):
        t = run(api, trial_id)
        if t["fidelity"] is not None:
            return t
        assert t["state"] == "faulted", t
        r = api.post(f"/api/v1/trials/{trial_id}/rerun", json={"reason": t["fault_reason"][:200]})
        assert r.status_code == 201, r.text
        trial_id = r.json()["id"]
    raise AssertionError(f"no run of the trial got a sample in {tries} tries")


@pytest.mark.parametrize("scale", [0.8, 1.2])
def test_a_mis_scaled_force_sensor_is_flagged_through_udp(api, udp_rig, scale):
    udp_rig(force_scale=scale)
    s = make_session(api, protocol=small_protocol(trial_duration_s=1.0))
    cal = _calibrate(api, s["id"])
    assert cal["rig_mode"] == "udp" and cal["gain"] == pytest.approx(scale, abs=0.02)
    _, trial = current(api, s["id"])
    t = _run_checked(api, trial["id"])
    f = t["fidelity"]
    assert f["force_gain"] == pytest.approx(cal["gain"]) and f["flagged"] is True
    reason = next(r for r in f["reasons"] if r.startswith("force gain"))
    assert reason.startswith(f"force gain {scale:.2f} (calibrated ") and "over the limit of 10 %" in reason
    page = api.get(f"/sessions/{s['id']}").text
    assert 'id="force-calibration" data-state="off"' in page


def test_a_clean_sensor_calibrates_to_one_through_udp_and_is_never_flagged_for_it(api, udp_rig):
    udp_rig()
    s = make_session(api, protocol=small_protocol(trial_duration_s=1.0))
    for mass in (0.2, 0.5, 2.0):
        assert _calibrate(api, s["id"], mass)["gain"] == pytest.approx(1.0, abs=0.02)
    _, trial = current(api, s["id"])
    t = _run_checked(api, trial["id"])
    f = t["fidelity"]
    assert f["force_gain"] == pytest.approx(1.0, abs=0.02)
    assert not any(r.startswith("force gain") for r in f["reasons"]), f["reasons"]
    # A paced 1 kHz run on a loaded 2-core machine may come late or fault on timing (the
    # loop doing its job; the unpaced UDP run of tests/sim_backend/test_fidelity_udp.py
    # shows a clean rig is never flagged): a run that went to its end on time is not.
    if t["state"] == "awaiting_responses" and f["late_samples"] <= 20:
        assert f["flagged"] is False, f["reasons"]


def test_the_cli_calibrates_a_session_at_the_rig(api, cli, capsys):
    s = make_session(api)
    assert cli(["calibrate-force", "E", "S01", "--reference-mass-kg", "0.5"]) == 0
    out = capsys.readouterr()
    assert "E, S01: force gain 1.000 (sim rig): ok" in out.out
    assert [c["created_by"] for c in api.get(URL.format(s["id"])).json()] == ["cli"]
    assert cli(["calibrate-force", "E", "S01", "--reference-mass-kg", "0"]) != 0
    assert "reference_mass_kg" in capsys.readouterr().err
    assert cli(["calibrate-force", "E", "S99", "--reference-mass-kg", "0.5"]) != 0
    assert "S99" in capsys.readouterr().err


def test_the_protocol_sets_the_limit_on_the_gain(api, database):
    s = make_session(api, protocol=small_protocol(fidelity={"force_gain_rel": 0.25}))
    _off_gain(database, s["id"], 0.8)
    _, trial = current(api, s["id"])
    f = run(api, trial["id"])["fidelity"]
    assert f["force_gain"] == pytest.approx(0.8)
    assert not any(r.startswith("force gain") for r in f["reasons"])  # 20 % is within this protocol's 25 %
    r = api.post("/api/v1/experiments", json={"name": "F", "protocol": small_protocol(fidelity={"force_gain_rel": 0})})
    assert r.status_code == 422 and "protocol.fidelity.force_gain_rel" in r.text


def test_no_calibration_while_a_trial_of_the_session_runs(api, database):
    s = make_session(api)
    _, trial = current(api, s["id"])
    with database.unit_of_work() as db:  # the rig is busy with a run
        db.execute(update(Trial).where(Trial.id == trial["id"]).values(state="running"))
    r = api.post(URL.format(s["id"]), json={"reference_mass_kg": 0.5})
    assert r.status_code == 409 and "calibrate between trials" in r.text
    assert api.get(URL.format(s["id"])).json() == []
