"""The power API: start (202 and a URL to poll), progress, the stored result, cancel, and bad requests."""

from __future__ import annotations

import re
import time

import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from tests.conftest import make_user
from tests.power.helpers import law_protocol


@pytest.fixture
def api(settings, database):
    # the studies run in the job's own thread (no Dask processes to start in a test)
    app = create_app(settings.model_copy(update={"power_workers": 0}), database=database)
    token = make_user(database)
    with TestClient(app) as c:
        c.headers["Authorization"] = f"Bearer {token}"
        yield c


def _experiment(api, name="plan") -> int:
    r = api.post("/api/v1/experiments", json={"name": name, "protocol": law_protocol().model_dump(mode="json")})
    assert r.status_code == 201, r.text
    return r.json()["id"]


def _wait(api, url, until, timeout=300.0):
    deadline = time.monotonic() + timeout
    while True:
        body = api.get(url).json()
        if body["status"] in until:
            return body
        assert time.monotonic() < deadline, body
        time.sleep(0.2)


def test_before_any_run_the_result_is_404_saying_how_to_start_one(api):
    eid = _experiment(api)
    r = api.get(f"/api/v1/experiments/{eid}/power")
    assert r.status_code == 404
    assert r.json()["detail"] == (
        f"experiment {eid} has no power analysis yet: start one with POST /api/v1/experiments/{eid}/power"
    )


def test_a_run_goes_from_start_to_its_stored_result(api):
    eid = _experiment(api)
    r = api.post(f"/api/v1/experiments/{eid}/power", json={"subjects": [8, 4], "studies": 20, "seed": 5})
    assert r.status_code == 202, r.text
    url = f"/api/v1/experiments/{eid}/power"
    assert r.headers["location"] == url and r.json()["poll"] == url
    assert r.json()["status"] == "running" and r.json()["subjects"] == [4, 8]
    body = _wait(api, url, {"complete", "failed"})
    assert body["status"] == "complete", body["error"]
    assert body["studies_done"] == 20 and body["seconds_left"] is None
    result = body["result"]
    assert result["seed"] == 5 and result["studies"] == 20 and result["subjects"] == [4, 8]
    test = result["tests"][0]
    assert {"name", "measure", "effect", "by_n"} <= set(test)
    assert [b["n"] for b in test["by_n"]] == [4, 8]
    assert {"n", "power", "ci", "studies"} <= set(test["by_n"][0])
    # the stored result is the one a second read returns
    assert api.get(url).json()["result"] == result


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ({"subjects": [1, 10]}, "subjects must list sample sizes between 2 and 500 (got 1)"),
        ({"subjects": [6, 6]}, "subjects must not repeat a sample size"),
        ({"studies": 0}, "studies must be >= 1"),
        ({"alpha": 1.5}, "alpha must be < 1"),
        ({"seed": -1}, "seed must be >= 0"),
        ({"workers": 3}, "workers"),
    ],
)
def test_a_bad_request_names_the_field_and_the_rule_and_starts_nothing(api, body, message):
    eid = _experiment(api)
    r = api.post(f"/api/v1/experiments/{eid}/power", json=body)
    assert r.status_code == 422
    assert any(message in e["msg"] for e in r.json()["errors"]), r.json()
    assert api.get(f"/api/v1/experiments/{eid}/power").status_code == 404


def test_only_a_draft_experiment_is_planned(api):
    eid = _experiment(api)
    subject = api.post("/api/v1/subjects", json={"code": "S01", "consent": {"by": "test"}}).json()
    assert api.post(f"/api/v1/experiments/{eid}/sessions", json={"subject_id": subject["id"]}).status_code == 201
    r = api.post(f"/api/v1/experiments/{eid}/power", json={})
    assert r.status_code == 409
    assert r.json()["detail"] == f"experiment {eid} is active: a power analysis plans a draft experiment"


def test_one_run_at_a_time_and_a_cancel_stops_it(api):
    eid = _experiment(api)
    url = f"/api/v1/experiments/{eid}/power"
    assert api.post(f"{url}/cancel").status_code == 404  # nothing to cancel yet
    assert api.post(url, json={"subjects": [30], "studies": 20000}).status_code == 202
    again = api.post(url, json={})
    assert again.status_code == 409 and "is running" in again.json()["detail"]
    r = api.post(f"{url}/cancel")
    assert r.status_code == 200 and r.json()["status"] == "running"
    body = _wait(api, url, {"cancelled", "complete", "failed"})
    assert body["status"] == "cancelled" and body["result"] is None
    assert body["studies_done"] < 20000
    assert api.post(f"{url}/cancel").status_code == 409  # it is over
    # a new run may start now
    assert api.post(url, json={"subjects": [3], "studies": 10}).status_code == 202
    assert _wait(api, url, {"complete", "failed"})["status"] == "complete"


def test_the_staircase_presets_pse_and_jnd_tests_are_in_the_result_and_on_the_page(api):
    r = api.post("/api/v1/experiments", json={"name": "jnd plan", "preset": "weight-jnd-staircase"})
    eid = r.json()["id"]
    url = f"/api/v1/experiments/{eid}/power"
    assert api.post(url, json={"subjects": [3, 4], "studies": 3, "seed": 2}).status_code == 202
    body = _wait(api, url, {"complete", "failed"})
    assert body["status"] == "complete", body["error"]
    pse = [t for t in body["result"]["tests"] if t["measure"] == "pse_kg"]
    assert [t["effect"] for t in pse] == ["m1_kg", "size", "m1_kg × size"]
    assert all(b["studies"] == 3 for t in pse for b in t["by_n"])
    login = api.post("/login", data={"username": "alice", "password": "correct horse battery"}, follow_redirects=False)
    assert login.status_code == 303
    page = api.get(f"/experiments/{eid}/power").text
    assert "PSE (kg): m1_kg × size (repeated measures) — m1_kg" in page
    assert "JND (kg): power against the number of subjects" in page  # its chart


def test_the_power_page_plans_an_assumed_pse_change_of_an_adaptive_protocol(api):
    r = api.post("/api/v1/experiments", json={"name": "jnd shift", "preset": "weight-jnd-staircase"})
    eid = r.json()["id"]
    login = api.post("/login", data={"username": "alice", "password": "correct horse battery"}, follow_redirects=False)
    assert login.status_code == 303
    page = api.get(f"/experiments/{eid}/power").text
    assert 'id="power-pse-shift"' in page
    csrf = re.search(r'name="csrf_token" value="([^"]+)"', page).group(1)
    form = {"csrf_token": csrf, "subjects": "3", "studies": "2", "alpha": "0.05", "seed": "4"}
    bad = api.post(f"/experiments/{eid}/power", data={**form, "pse_shift": "-150"})
    assert bad.status_code == 422 and 'id="error-pse_shift"' in bad.text
    assert api.post(f"/experiments/{eid}/power", data={**form, "pse_shift": "lots"}).status_code == 422
    ok = api.post(f"/experiments/{eid}/power", data={**form, "pse_shift": "5"}, follow_redirects=False)
    assert ok.status_code == 303, ok.text
    body = _wait(api, f"/api/v1/experiments/{eid}/power", {"complete", "failed"})
    assert body["status"] == "complete", body["error"]
    assert body["pse_shift"] == pytest.approx(0.05) and body["result"]["pse_shift"] == pytest.approx(0.05)
    assert 'value="5"' in api.get(f"/experiments/{eid}/power").text  # the form offers it again
    # an experiment without an adaptive procedure has no PSE to shift
    other = api.post("/api/v1/experiments", json={"name": "exp1 plan", "preset": "rahman2011-exp1"}).json()["id"]
    assert 'id="power-pse-shift"' not in api.get(f"/experiments/{other}/power").text
    r = api.post(f"/api/v1/experiments/{other}/power", json={"pse_shift": -1})
    assert r.status_code == 422 and "pse_shift" in r.text
