"""Sessions and the trial lifecycle through the JSON API."""

from __future__ import annotations

import pytest

from app.protocols import Protocol, build_schedule, derive_session_seed
from tests.sessions.helpers import answer_all, current, make_session, run, small_protocol


def test_session_schedule_is_reproducible_and_hashed(api):
    s = make_session(api, preset="rahman2011-exp1")
    assert s["n_slots"] == 36 and len(s["trials"]) == 36
    assert s["status"] == "scheduled" and s["current_slot"] == 0
    assert all(t["state"] == "pending" and t["attempt"] == 1 for t in s["trials"])
    assert len({t["condition_key"] for t in s["trials"]}) == 36
    # the stored schedule is the one the protocol, seed and subject give
    e = api.get(f"/api/v1/experiments/{s['experiment_id']}").json()
    protocol = Protocol.model_validate(e["protocol"])
    seed = derive_session_seed(protocol.order.seed, "S01", 0)
    assert s["seed"] == seed
    assert [t["condition_key"] for t in s["trials"]] == build_schedule(protocol, seed, subject_index=0).condition_keys
    import hashlib
    import json

    canonical = json.dumps(s["schedule"], sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    assert hashlib.sha256(canonical.encode()).hexdigest() == s["schedule_sha256"]


def test_session_errors(api):
    s = make_session(api)
    r = api.post(f"/api/v1/experiments/{s['experiment_id']}/sessions", json={"subject_id": s["subject_id"]})
    assert r.status_code == 409 and "already has a session" in r.json()["detail"]
    r = api.post(f"/api/v1/experiments/{s['experiment_id']}/sessions", json={"subject_id": 999})
    assert r.status_code == 404
    r = api.post("/api/v1/experiments/999/sessions", json={"subject_id": s["subject_id"]})
    assert r.status_code == 404
    r = api.post(f"/api/v1/experiments/{s['experiment_id']}/sessions", json={"subject_id": "x"})
    assert r.status_code == 422 and "subject_id must be an integer" in r.json()["detail"]
    r = api.post(f"/api/v1/experiments/{s['experiment_id']}/sessions", json={"subject_id": 0})
    assert r.status_code == 422 and "subject_id must be > 0" in r.json()["detail"]
    assert api.get("/api/v1/sessions/999").status_code == 404
    assert api.get("/api/v1/trials/999").status_code == 404
    assert api.post("/api/v1/trials/999/run").status_code == 404


def test_run_answer_complete_and_advance(api):
    s = make_session(api)
    _, t = current(api, s["id"])
    done = run(api, t["id"])
    assert done["state"] == "awaiting_responses", done
    m = done["metrics"]
    assert m["peak_load_force"] > 0 and m["peak_velocity"] > 0 and m["peak_acceleration"] > 0
    assert done["n_samples"] == 5001
    prov = done["provenance"]
    assert prov["rig"]["kind"] == "sim" and prov["model"]["mass_law"]["kind"] == "constant"
    assert prov["software"]["assistlab"]
    s2 = api.get(f"/api/v1/sessions/{s['id']}").json()
    assert s2["status"] == "running"
    answer_all(api, t["id"])
    t_done = api.get(f"/api/v1/trials/{t['id']}").json()
    assert t_done["state"] == "complete" and len(t_done["responses"]) == 11
    s3, t2 = current(api, s["id"])
    assert s3["current_slot"] == 1 and t2["slot"] == 1 and t2["state"] == "pending"
    run(api, t2["id"])
    answer_all(api, t2["id"])
    s4 = api.get(f"/api/v1/sessions/{s['id']}").json()
    assert s4["status"] == "complete" and s4["slots_complete"] == 2


def test_only_the_current_pending_trial_runs(api):
    s = make_session(api)
    _, t = current(api, s["id"])
    other = [x for x in s["trials"] if x["id"] != t["id"]][0]
    r = api.post(f"/api/v1/trials/{other['id']}/run")
    assert r.status_code == 409 and "not the session's current trial" in r.json()["detail"]
    run(api, t["id"])
    r = api.post(f"/api/v1/trials/{t['id']}/run")
    assert r.status_code == 409 and "awaiting_responses" in r.json()["detail"]


def test_response_before_run_is_409(api):
    s = make_session(api)
    _, t = current(api, s["id"])
    r = api.post(
        f"/api/v1/trials/{t['id']}/responses",
        json={"kind": "maneuverability", "value": 1},
        headers={"Idempotency-Key": "a"},
    )
    assert r.status_code == 409 and "not awaiting responses" in r.json()["detail"]


def test_faulted_run_and_rerun_keeps_old_attempt(api):
    # A gain far outside the stable region of (G, servo_tau): the run faults, not garbage.
    s = make_session(api, protocol=small_protocol(rig={"gain": 5000.0}))
    _, t = current(api, s["id"])
    done = run(api, t["id"])
    assert done["state"] == "faulted" and done["fault_reason"]
    r = api.post(
        f"/api/v1/trials/{t['id']}/responses",
        json={"kind": "maneuverability", "value": 1},
        headers={"Idempotency-Key": "a"},
    )
    assert r.status_code == 409
    r = api.post(f"/api/v1/trials/{t['id']}/rerun", json={"reason": "fault"})
    assert r.status_code == 201
    new = r.json()
    assert new["attempt"] == 2 and new["slot"] == t["slot"] and new["state"] == "pending"
    s2 = api.get(f"/api/v1/sessions/{s['id']}").json()
    attempts = [x for x in s2["trials"] if x["slot"] == t["slot"]]
    assert [(a["attempt"], a["state"], a["superseded"]) for a in attempts] == [
        (1, "faulted", True),
        (2, "pending", False),
    ]
    assert api.post(f"/api/v1/trials/{t['id']}/rerun").status_code == 409  # the old attempt is no longer current
    assert api.post(f"/api/v1/trials/{t['id']}/run").status_code == 409


def test_rerun_spoiled_trial_and_rules(api):
    s = make_session(api)
    _, t = current(api, s["id"])
    assert api.post(f"/api/v1/trials/{t['id']}/rerun").status_code == 409  # pending: nothing to re-run
    run(api, t["id"])
    new = api.post(f"/api/v1/trials/{t['id']}/rerun", json={"reason": "subject sneezed"}).json()
    r = api.post(
        f"/api/v1/trials/{t['id']}/responses",
        json={"kind": "maneuverability", "value": 1},
        headers={"Idempotency-Key": "old"},
    )
    assert r.status_code == 409 and "superseded" in r.json()["detail"]
    assert run(api, new["id"])["state"] == "awaiting_responses"


def test_abandon(api):
    s = make_session(api)
    r = api.post(f"/api/v1/sessions/{s['id']}/abandon", json={"reason": "subject left"})
    assert r.status_code == 200 and r.json()["status"] == "abandoned" and r.json()["abandon_reason"] == "subject left"
    _, t = current(api, s["id"])
    assert api.post(f"/api/v1/trials/{t['id']}/run").status_code == 409
    assert api.post(f"/api/v1/sessions/{s['id']}/abandon", json={"reason": "again"}).status_code == 409
    assert api.post(f"/api/v1/sessions/{s['id']}/abandon", json={"reason": ""}).status_code == 422


def test_stale_run_is_faulted_on_restart(app, api, database):
    import datetime as dt

    from app.sessions import service
    from app.sessions.models import Trial

    s = make_session(api)
    _, t = current(api, s["id"])
    with database.unit_of_work() as db:
        service.begin_run(db, t["id"], actor="test")  # marked running, but no run started
        trial = db.get(Trial, t["id"])
        trial.started_at = trial.started_at - dt.timedelta(minutes=5)
    app.state.runner.recover()
    body = api.get(f"/api/v1/trials/{t['id']}").json()
    assert body["state"] == "faulted" and "re-run" in body["fault_reason"]
    assert api.post(f"/api/v1/trials/{t['id']}/rerun").status_code == 201


def test_a_run_lost_while_the_server_keeps_going_is_faulted_by_the_watchdog(app, api, database):
    # The rig process died (or the server restarted before the run looked lost, so the
    # start-up check passed it): no request touches the trial, and the runner page offers
    # no action on a running trial, so the watchdog must fault it by itself.
    import datetime as dt
    import time

    from app.sessions import service
    from app.sessions.models import Trial
    from app.sessions.runner import TrialRunner

    assert app.state.runner.watchdog_alive  # every served app watches (every few s)
    lost = make_session(api, code="S01", name="E1")
    alive = make_session(api, code="S02", name="E2")
    _, t_lost = current(api, lost["id"])
    _, t_alive = current(api, alive["id"])
    with database.unit_of_work() as db:
        service.begin_run(db, t_lost["id"], actor="test")  # marked running, but no run started
        service.begin_run(db, t_alive["id"], actor="test")  # a run that may still be going
        db.get(Trial, t_lost["id"]).started_at -= dt.timedelta(minutes=5)
    watchdog = TrialRunner(database)
    watchdog.start_watchdog(0.05)
    try:
        deadline = time.monotonic() + 10
        while api.get(f"/api/v1/trials/{t_lost['id']}").json()["state"] == "running":
            assert time.monotonic() < deadline, "the lost run was never faulted"
            time.sleep(0.05)
    finally:
        watchdog.shutdown()
    assert not watchdog.watchdog_alive
    body = api.get(f"/api/v1/trials/{t_lost['id']}").json()
    assert body["state"] == "faulted" and "re-run" in body["fault_reason"]
    assert api.get(f"/api/v1/trials/{t_alive['id']}").json()["state"] == "running"  # within its time: left alone
    assert api.post(f"/api/v1/trials/{t_lost['id']}/rerun").status_code == 201


def test_virtual_dry_run_completes_session(api, database):
    from app.dryruns.service import dry_run_session

    s = make_session(
        api,
        protocol=small_protocol(
            instruments={
                "maneuverability": True,
                "performance": {"criteria": ["safety", "motion"]},
                "weight_estimation": {"method": "constant_stimuli", "references_kg": [0.01, 0.03], "repeats": 2},
            }
        ),
    )
    dry_run_session(database, s["id"])
    done = api.get(f"/api/v1/sessions/{s['id']}").json()
    assert done["status"] == "complete"
    t = api.get(f"/api/v1/trials/{done['trials'][0]['id']}").json()
    kinds = [r["kind"] for r in t["responses"]]
    assert (
        kinds.count("maneuverability") == 1 and kinds.count("performance") == 2 and kinds.count("weight_judgement") == 4
    )
    assert all(-2 <= r["value"] <= 2 for r in t["responses"] if r["kind"] == "maneuverability")


def test_rig_profile_stored_and_recorded_in_provenance(api):
    s = make_session(api)
    r = api.patch(
        f"/api/v1/experiments/{s['experiment_id']}", json={"rig_profile": {"name": "lab-1", "command_limit_v": 0}}
    )
    assert r.status_code == 422 and "rig_profile.command_limit_v must be > 0" in r.json()["detail"]
    r = api.patch(
        f"/api/v1/experiments/{s['experiment_id']}", json={"rig_profile": {"name": "lab-1", "force_gain_n_per_v": 12.5}}
    )
    assert r.status_code == 200 and r.json()["rig_profile"]["force_gain_n_per_v"] == 12.5
    _, t = current(api, s["id"])
    done = run(api, t["id"])
    assert done["provenance"]["rig_profile"]["name"] == "lab-1"


def test_every_metric_column_is_filled(api):
    s = make_session(api)
    _, t = current(api, s["id"])
    metrics = run(api, t["id"])["metrics"]
    assert all(v is not None for v in metrics.values()), metrics
    assert metrics["time_peak_load_force"] <= metrics["time_peak_displacement"]


def test_signals_stored_as_compressed_float32(api, database):
    import numpy as np

    from app.sessions.models import Trial
    from app.sessions.rig import SIGNAL_NAMES, decode_signals

    s = make_session(api)
    _, t = current(api, s["id"])
    done = run(api, t["id"])
    with database.unit_of_work(write=False) as db:
        trial = db.get(Trial, t["id"])
        blob, encoding = trial.signals, trial.signals_encoding
    assert len(blob) < done["n_samples"] * len(SIGNAL_NAMES) * 4  # compressed below raw float32
    signals = decode_signals(blob, encoding)
    assert set(signals) == set(SIGNAL_NAMES) and all(v.dtype == np.float32 for v in signals.values())
    assert len(signals["t"]) == done["n_samples"]
    np.testing.assert_allclose(np.abs(signals["force"]).max(), done["metrics"]["peak_load_force"], rtol=1e-6)
    np.testing.assert_allclose(np.abs(signals["v"]).max(), done["metrics"]["peak_velocity"], rtol=1e-6)


def test_the_session_json_lists_each_attempt_as_the_trial_json_shows_it(api):
    # The session JSON reads its 100+ attempts as light rows, the trial JSON as an ORM
    # object: the same fields must come out, metrics, times and fault reasons included.
    s = make_session(api)
    _, t = current(api, s["id"])
    done = run(api, t["id"])
    assert done["metrics"] is not None and done["started_at"] is not None
    answer_all(api, t["id"])
    _, second = current(api, s["id"])
    run(api, second["id"])
    again = api.post(f"/api/v1/trials/{second['id']}/rerun", json={"reason": "spoiled"})
    assert again.status_code == 201
    listed = api.get(f"/api/v1/sessions/{s['id']}").json()["trials"]
    assert any(x["metrics"] for x in listed) and any(x["superseded"] for x in listed)
    for entry in listed:
        full = api.get(f"/api/v1/trials/{entry['id']}").json()
        assert entry == {**full, "responses": None, "provenance": None}, entry["id"]


def test_each_lifespan_stops_its_own_trial_runner(settings, database):
    # Two lifespans of one app (as tests do): each one's end stops the runner it started.
    from fastapi.testclient import TestClient

    from app.main import create_app

    app = create_app(settings, database=database)
    with TestClient(app):
        first = app.state.runner
        with TestClient(app):
            second = app.state.runner
            assert first is not second and first.watchdog_alive and second.watchdog_alive
        assert not second.watchdog_alive and first.watchdog_alive
    assert not first.watchdog_alive


def test_without_a_running_trial_runner_a_run_is_a_503_and_changes_nothing(settings, database):
    # An app served without its lifespan (uvicorn --lifespan off), or after it ended, has
    # no trial runner: starting a trial or a dry run says so (503) instead of a 500, and
    # the trial stays pending. With the lifespan running, the same request runs it.
    from fastapi.testclient import TestClient

    from app.main import create_app
    from tests.conftest import make_user

    app = create_app(settings, database=database)
    token = make_user(database)
    with TestClient(app, headers={"Authorization": f"Bearer {token}"}) as c:
        sid = make_session(c, protocol=small_protocol())["id"]
        assert app.state.runner.watchdog_alive
        with TestClient(app, headers={"Authorization": f"Bearer {token}"}):
            pass  # a second lifespan ends: the first one's runner is the app's again
        assert app.state.runner.watchdog_alive
    c = TestClient(app, headers={"Authorization": f"Bearer {token}"})  # no lifespan now
    _s, trial = current(c, sid)
    r = c.post(f"/api/v1/trials/{trial['id']}/run")
    assert r.status_code == 503
    assert r.json()["code"] == "unavailable" and "trial runner is not started" in r.json()["detail"]
    assert c.get(f"/api/v1/trials/{trial['id']}").json()["state"] == "pending"
    with TestClient(app, headers={"Authorization": f"Bearer {token}"}) as c2:
        done = run(c2, trial["id"])
        assert done["state"] == "awaiting_responses"


def test_reaping_several_lost_runs_does_not_deadlock_with_a_request_holding_one(api, database):
    # PostgreSQL: the audit chain has one lock. The reaper used to take it with its first
    # fault and then wait for the next lost trial's row, while a request that held that
    # row waited for the chain: "deadlock detected", a 500 (seen in the crash test). Now
    # the reaper locks every row first, so it waits without the chain's lock.
    import datetime as dt
    import threading
    import time

    from app.audit import service as audit
    from app.sessions import repository as repo
    from app.sessions import service
    from app.sessions.models import Trial

    if database.is_sqlite:
        pytest.skip("SQLite runs one writer at a time: its writers never wait on each other's rows")
    lost = []
    for code in ("S01", "S02"):
        s = make_session(api, code=code, name=f"E-{code}")
        _, t = current(api, s["id"])
        with database.unit_of_work() as db:
            service.begin_run(db, t["id"], actor="test")  # marked running; nothing runs it
            db.get(Trial, t["id"]).started_at -= dt.timedelta(minutes=5)
        lost.append(t["id"])
    holding, errors = threading.Event(), []

    def request_holding_the_second_row():
        try:
            with database.unit_of_work() as db:
                repo.lock_trials(db, [lost[1]])
                holding.set()
                time.sleep(1.0)  # the reaper runs meanwhile
                audit.record(db, actor="test", action="test.touch", entity="trial", entity_id=lost[1])
        except Exception as exc:  # noqa: BLE001 - the test reports it
            errors.append(exc)

    t1 = threading.Thread(target=request_holding_the_second_row)
    t1.start()
    assert holding.wait(10)
    with database.unit_of_work() as db:
        assert service.reap_stale_runs(db) == 2  # waits for the row, then faults both
    t1.join(10)
    assert errors == []
    states = [api.get(f"/api/v1/trials/{tid}").json()["state"] for tid in lost]
    assert states == ["faulted", "faulted"]
