"""Pause/resume over the JSON API, and a rig fault mid-trial keeps its reason and its samples."""

from __future__ import annotations

from tests.sessions.helpers import current, make_session, run, small_protocol


def test_pause_refuses_runs_until_resumed(api):
    session = make_session(api)
    assert api.post(f"/api/v1/sessions/{session['id']}/pause").status_code == 409  # not running yet
    _, trial = current(api, session["id"])
    run(api, trial["id"])
    rerun = api.post(f"/api/v1/trials/{trial['id']}/rerun").json()
    paused = api.post(f"/api/v1/sessions/{session['id']}/pause")
    assert paused.status_code == 200 and paused.json()["status"] == "paused"
    refused = api.post(f"/api/v1/trials/{rerun['id']}/run")
    assert refused.status_code == 409 and "paused" in refused.json()["detail"]
    assert api.post(f"/api/v1/sessions/{session['id']}/resume").json()["status"] == "running"
    assert api.post(f"/api/v1/sessions/{session['id']}/resume").status_code == 409
    assert run(api, rerun["id"])["state"] == "awaiting_responses"
    assert api.post(f"/api/v1/sessions/{session['id']}/pause").status_code == 200
    abandoned = api.post(f"/api/v1/sessions/{session['id']}/abandon", json={"reason": "fire alarm"})
    assert abandoned.json()["status"] == "abandoned"


def test_a_fault_mid_trial_is_stored_with_its_reason_and_rerunnable(api):
    protocol = small_protocol()
    protocol["rig"]["stroke"] = 0.01
    session = make_session(api, protocol=protocol)
    _, trial = current(api, session["id"])
    done = run(api, trial["id"])
    assert done["state"] == "faulted" and done["fault_reason"].startswith("stroke exceeded at t = ")
    assert done["metrics"]["peak_displacement"] > 0.009 and done["n_samples"] > 100
    again = api.post(f"/api/v1/trials/{trial['id']}/rerun")
    assert again.status_code == 201 and again.json()["attempt"] == 2
