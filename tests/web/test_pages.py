"""The dashboard's pages over the real services: login, experiments, subjects, the session runner."""

from __future__ import annotations

import json
import re
import time

from app.protocols import get_preset
from tests.web.conftest import created_id, form_post, htmx


def _experiment(client, name="Pilot", preset="rahman2011-exp1") -> int:
    return created_id(form_post(client, "/experiments/new", {"name": name, "source": "preset", "preset": preset}))


def _subject(client, code="S01") -> int:
    r = form_post(client, "/subjects", {"code": code, "consent": "1"})
    assert r.status_code == 303, r.text
    page = client.get("/subjects").text
    return int(re.search(rf'data-subject-id="(\d+)"><td><a href="/subjects/\d+">{code}<', page).group(1))


def _session(client, experiment_id, subject_id, operator="person") -> int:
    return created_id(
        form_post(
            client, f"/experiments/{experiment_id}/sessions", {"subject_id": str(subject_id), "operator": operator}
        )
    )


def test_pages_redirect_to_login_and_login_sets_the_api_cookies(client, database):
    r = client.get("/", follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"].startswith("/login?next=")
    from tests.conftest import make_user

    make_user(database)
    bad = client.post("/login", data={"username": "alice", "password": "wrong password"})
    assert bad.status_code == 401 and "invalid username or password" in bad.text.lower()
    ok = client.post(
        "/login",
        data={"username": "alice", "password": "correct horse battery", "next": "//evil.example"},
        follow_redirects=False,
    )
    assert ok.status_code == 303 and ok.headers["location"] == "/"
    assert client.cookies.get("assistlab_session") and client.cookies.get("assistlab_csrf")
    assert client.get("/api/v1/auth/me").json()["user"]["username"] == "alice"
    page = client.get("/")
    assert page.status_code == 200 and "Experiments" in page.text
    assert page.headers["vary"] == "HX-Request"
    assert "script-src 'self'" in page.headers["content-security-policy"]


def test_writes_without_the_csrf_token_are_refused(browser_client):
    r = browser_client.post("/subjects", data={"code": "S01"}, follow_redirects=False)
    assert r.status_code == 403
    assert "CSRF" in r.text and r.headers["content-type"].startswith("text/html")


def test_new_experiment_shows_the_api_messages_beside_the_field(browser_client):
    doc = get_preset("rahman2011-exp1").model_dump(mode="json")
    doc["mass_conditions"][0]["m1"] = -1
    r = form_post(browser_client, "/experiments/new", {"name": "", "source": "json", "protocol_json": json.dumps(doc)})
    assert r.status_code == 422
    assert 'id="error-name"' in r.text
    assert "protocol.mass_conditions[0].m1 must be &gt; 0" in r.text
    r = form_post(
        browser_client,
        "/experiments/new",
        {"name": "X", "source": "file"},
        files={"protocol_file": ("p.json", b"{not json", "application/json")},
    )
    assert r.status_code == 422 and "protocol is not valid JSON" in r.text
    r = form_post(browser_client, "/experiments/new", {"name": "X", "source": "json", "protocol_json": "[" * 100_000})
    assert r.status_code == 422 and "protocol is nested too deeply" in r.text
    good = json.dumps(get_preset("rahman2011-exp2").model_dump(mode="json")).encode()
    r = form_post(
        browser_client,
        "/experiments/new",
        {"name": "Imported", "source": "file"},
        files={"protocol_file": ("p.json", good, "application/json")},
    )
    experiment_id = created_id(r)
    page = browser_client.get(f"/experiments/{experiment_id}").text
    assert "Imported" in page and f"/api/v1/experiments/{experiment_id}/protocol" in page


def test_subject_register_edit_and_consent(browser_client):
    r = form_post(browser_client, "/subjects", {"code": "bad code!"})
    assert r.status_code == 422 and 'id="error-code"' in r.text
    subject_id = _subject(browser_client, "S07")
    r = form_post(browser_client, f"/subjects/{subject_id}", {"code": "S07", "age": "200"})
    assert r.status_code == 422 and "age must be &lt;= 120" in r.text
    r = form_post(
        browser_client,
        f"/subjects/{subject_id}",
        {"code": "S07", "age": "31", "handedness": "left", "consent": "1", "consent_by": "Dr. R"},
    )
    assert r.status_code == 303
    page = browser_client.get(f"/subjects/{subject_id}").text
    assert "taken by Dr. R" in page and 'value="31"' in page


def _wait_state(client, session_id, wanted, timeout=30.0):
    deadline = time.monotonic() + timeout
    while True:
        r = htmx(client, "GET", f"/sessions/{session_id}")
        if r.status_code == 200 and f'data-trial-state="{wanted}"' in r.text:
            return r.text
        assert time.monotonic() < deadline, f"trial never reached {wanted}"
        time.sleep(0.05)


def test_session_runner_run_pause_resume_rerun_and_abandon(browser_client):
    experiment_id = _experiment(browser_client)
    session_id = _session(browser_client, experiment_id, _subject(browser_client))
    page = browser_client.get(f"/sessions/{session_id}")
    assert page.status_code == 200 and 'id="run-button"' in page.text and "<html" in page.text
    fragment = htmx(browser_client, "GET", f"/sessions/{session_id}")
    assert "<html" not in fragment.text and 'id="session-live"' in fragment.text
    digest = fragment.text.split('"v": "')[1].split('"')[0]
    unchanged = htmx(browser_client, "GET", f"/sessions/{session_id}?v={digest}")
    assert unchanged.status_code == 204
    trial_id = int(fragment.text.split('data-trial-id="')[1].split('"')[0])

    r = htmx(browser_client, "POST", f"/sessions/{session_id}/trials/{trial_id}/run")
    assert r.status_code == 200, r.text
    text = _wait_state(browser_client, session_id, "awaiting_responses")
    assert 'id="metrics"' in text and 'data-metric="peak_load_force"' in text
    assert 'id="waiting-for"' in text and "How easy and comfortable" in text  # maneuverability comes first

    # a spoiled trial: rerun keeps the old attempt
    r = htmx(browser_client, "POST", f"/sessions/{session_id}/trials/{trial_id}/rerun")
    assert r.status_code == 200 and 'data-attempt="2"' in r.text and "superseded" in r.text

    r = htmx(browser_client, "POST", f"/sessions/{session_id}/pause")
    assert 'data-status="paused"' in r.text and 'id="resume-button"' in r.text
    new_trial = int(r.text.split('data-trial-id="')[1].split('"')[0])
    refused = htmx(browser_client, "POST", f"/sessions/{session_id}/trials/{new_trial}/run")
    assert refused.status_code == 409 and "paused" in refused.text
    assert refused.headers["hx-retarget"] == "#flash"
    assert (
        browser_client.post(
            f"/api/v1/trials/{new_trial}/run", headers={"X-CSRF-Token": browser_client.cookies.get("assistlab_csrf")}
        ).status_code
        == 409
    )
    r = htmx(browser_client, "POST", f"/sessions/{session_id}/resume")
    assert 'data-status="running"' in r.text

    r = htmx(browser_client, "POST", f"/sessions/{session_id}/abandon", data={"reason": ""})
    assert r.status_code == 422
    r = htmx(browser_client, "POST", f"/sessions/{session_id}/abandon", data={"reason": "subject felt unwell"})
    assert 'data-status="abandoned"' in r.text and "subject felt unwell" in r.text


def test_trace_stream_ends_with_the_stored_signal(browser_client):
    experiment_id = _experiment(browser_client)
    session_id = _session(browser_client, experiment_id, _subject(browser_client))
    fragment = htmx(browser_client, "GET", f"/sessions/{session_id}").text
    trial_id = int(fragment.split('data-trial-id="')[1].split('"')[0])
    htmx(browser_client, "POST", f"/sessions/{session_id}/trials/{trial_id}/run")
    _wait_state(browser_client, session_id, "awaiting_responses")
    body = browser_client.get(f"/sessions/{session_id}/trials/{trial_id}/trace").text
    events = [block for block in body.split("\n\n") if block.startswith("event:")]
    assert events[-1].startswith("event: end")
    final = json.loads(events[-2].split("data: ", 1)[1])
    assert set(final) == {"t", "force", "x", "v"} and len(final["t"]) == 501  # 5 s at 1 kHz, every 10th


def test_dry_run_from_the_experiment_page_completes_the_session(browser_client):
    experiment_id = created_id(
        form_post(
            browser_client,
            "/experiments/new",
            {"name": "Small", "source": "json", "protocol_json": json.dumps(_small())},
        )
    )
    r = form_post(browser_client, f"/experiments/{experiment_id}/dry-run", {})
    session_id = created_id(r)
    deadline = time.monotonic() + 60
    while 'data-status="complete"' not in (text := htmx(browser_client, "GET", f"/sessions/{session_id}").text or ""):
        assert time.monotonic() < deadline
        time.sleep(0.1)
    assert 'value="2" max="2"' in text
    listing = browser_client.get("/").text
    assert "1 / 1" in listing


def _small():
    doc = get_preset("rahman2011-exp1").model_dump(mode="json")
    doc["mass_conditions"] = doc["mass_conditions"][:2]
    doc["box_sizes"] = doc["box_sizes"][:1]
    return doc
