"""Who may see and do what (docs/access.md): experiment members, the subject register, compare.

Two experimenters with an experiment each, a viewer, an admin. A non-member gets 404 for
another's experiment and everything in it (as if it did not exist); a viewer reads but
cannot write (403); the owner manages the members; an admin sees everything.
"""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from tests.conftest import make_user
from tests.sessions.helpers import current, make_session, run, small_protocol


@pytest.fixture
def lab(app, database):
    """alice owns experiment A (a session S01 with a run trial); bob owns B; vera views A; root is admin."""
    tokens = {
        "alice": make_user(database, "alice"),
        "bob": make_user(database, "bob"),
        "vera": make_user(database, "vera"),
        "root": make_user(database, "root", role="admin"),
    }
    clients = {}
    with TestClient(app) as base:
        for name, token in tokens.items():
            c = TestClient(app)
            c.headers["Authorization"] = f"Bearer {token}"
            clients[name] = c
        a = make_session(clients["alice"], code="S01", name="A")
        _, trial = current(clients["alice"], a["id"])
        run(clients["alice"], trial["id"])
        b = clients["bob"].post("/api/v1/experiments", json={"name": "B", "protocol": small_protocol()}).json()
        r = clients["alice"].post(
            f"/api/v1/experiments/{a['experiment_id']}/members", json={"username": "vera", "role": "viewer"}
        )
        assert r.status_code == 201, r.text
        yield {"c": clients, "a": a, "trial": trial, "b": b, "base": base}


def test_each_experimenter_lists_and_opens_only_their_experiments(lab):
    c, a, b = lab["c"], lab["a"], lab["b"]
    names = {name: [e["name"] for e in c[name].get("/api/v1/experiments").json()] for name in c}
    assert names == {"alice": ["A"], "bob": ["B"], "vera": ["A"], "root": ["A", "B"]}
    assert c["bob"].get(f"/api/v1/experiments/{a['experiment_id']}").status_code == 404
    assert c["alice"].get(f"/api/v1/experiments/{b['id']}").status_code == 404
    assert c["vera"].get(f"/api/v1/experiments/{a['experiment_id']}").json()["role"] == "viewer"
    assert c["root"].get(f"/api/v1/experiments/{b['id']}").json()["role"] == "admin"
    # and nothing inside it either: sessions, trials, exports, reports, pairing
    for url in (
        f"/api/v1/experiments/{a['experiment_id']}/sessions",
        f"/api/v1/sessions/{a['id']}",
        f"/api/v1/trials/{lab['trial']['id']}",
        f"/api/v1/experiments/{a['experiment_id']}/export?format=long",
        f"/api/v1/experiments/{a['experiment_id']}/analysis",
        f"/api/v1/sessions/{a['id']}/tablet",
    ):
        assert c["bob"].get(url).status_code == 404, url
        assert c["vera"].get(url).status_code == 200, url
    assert c["bob"].post(f"/api/v1/sessions/{a['id']}/pairing").status_code == 404
    assert c["bob"].delete(f"/api/v1/experiments/{a['experiment_id']}").status_code == 404


def test_a_viewer_reads_but_cannot_write(lab):
    vera, a, trial = lab["c"]["vera"], lab["a"], lab["trial"]
    writes = [
        ("patch", f"/api/v1/experiments/{a['experiment_id']}", {"description": "mine"}),
        ("post", f"/api/v1/sessions/{a['id']}/pause", None),
        ("post", f"/api/v1/sessions/{a['id']}/abandon", {"reason": "no"}),
        ("post", f"/api/v1/trials/{trial['id']}/rerun", {"reason": "no"}),
        ("post", f"/api/v1/sessions/{a['id']}/pairing", None),
        ("post", f"/api/v1/experiments/{a['experiment_id']}/members", {"username": "bob", "role": "owner"}),
    ]
    for method, url, body in writes:
        r = getattr(vera, method)(url, json=body) if body is not None else getattr(vera, method)(url)
        assert r.status_code == 403 and "viewer" in r.json()["detail"], (url, r.status_code, r.text)
    r = vera.post(
        f"/api/v1/trials/{trial['id']}/responses",
        json={"kind": "maneuverability", "value": 1},
        headers={"Idempotency-Key": "vera-1"},
    )
    assert r.status_code == 403


def test_the_owner_manages_members_and_a_removal_takes_effect_at_once(lab):
    c, a = lab["c"], lab["a"]
    url = f"/api/v1/experiments/{a['experiment_id']}/members"
    assert [(m["username"], m["role"]) for m in c["alice"].get(url).json()] == [("alice", "owner"), ("vera", "viewer")]
    r = c["alice"].post(url, json={"username": "bob", "role": "experimenter"})
    assert r.status_code == 201 and r.json()["role"] == "experimenter"
    bob_id = r.json()["user_id"]
    assert c["bob"].post(f"/api/v1/sessions/{a['id']}/pause").status_code in (200, 409)  # let in
    assert c["bob"].patch(f"/api/v1/experiments/{a['experiment_id']}", json={"description": "x"}).status_code == 403
    alice_id = c["alice"].get("/api/v1/auth/me").json()["user"]["id"]
    # the last owner cannot step down or be removed
    assert c["alice"].patch(f"{url}/{alice_id}", json={"role": "viewer"}).status_code == 409
    assert c["alice"].delete(f"{url}/{alice_id}").status_code == 409
    assert c["alice"].post(url, json={"username": "nobody", "role": "viewer"}).status_code == 404
    assert c["alice"].delete(f"{url}/{bob_id}").status_code == 204
    assert c["bob"].get(f"/api/v1/experiments/{a['experiment_id']}").status_code == 404


def test_subjects_are_a_lab_register_with_their_records_restricted(lab, app):
    c = lab["c"]
    alice_subject = next(s for s in c["alice"].get("/api/v1/subjects").json() if s["code"] == "S01")
    sid = alice_subject["id"]
    assert c["alice"].patch(f"/api/v1/subjects/{sid}", json={"notes": "left knee surgery"}).status_code == 200
    # bob sees the code (codes are lab-wide, so a subject can join his study), not the notes
    seen = {s["code"]: s for s in c["bob"].get("/api/v1/subjects").json()}
    assert seen["S01"]["notes"] is None and c["bob"].get(f"/api/v1/subjects/{sid}").json()["notes"] is None
    assert c["bob"].patch(f"/api/v1/subjects/{sid}", json={"notes": "mine now"}).status_code == 403
    # the viewer of the subject's experiment reads the notes but cannot change them
    assert c["vera"].get(f"/api/v1/subjects/{sid}").json()["notes"] == "left knee surgery"
    assert c["vera"].patch(f"/api/v1/subjects/{sid}", json={"age": 30}).status_code == 403
    assert c["root"].get(f"/api/v1/subjects/{sid}").json()["notes"] == "left knee surgery"
    # a subject bob registers is his to read and change
    mine = c["bob"].post("/api/v1/subjects", json={"code": "B01", "notes": "bob's", "consent": {"by": "test"}}).json()
    assert mine["notes"] == "bob's" and c["alice"].get(f"/api/v1/subjects/{mine['id']}").json()["notes"] is None


def test_compare_needs_the_other_experiment_too(lab):
    c, a, b = lab["c"], lab["a"], lab["b"]
    r = c["alice"].get(f"/api/v1/experiments/{a['experiment_id']}/analysis", params={"compare": b["id"]})
    assert r.status_code == 404
    r = c["alice"].get(f"/experiments/{a['experiment_id']}/report", params={"compare": b["id"]})
    assert r.status_code == 404


def test_pages_follow_the_same_rules(app, database, lab):
    a = lab["a"]
    make_user(database, "pat", password="pat-password-12")
    with TestClient(app) as browser:
        login = browser.post("/api/v1/auth/login", json={"username": "pat", "password": "pat-password-12"})
        csrf = login.json()["csrf_token"]
        assert "A</a>" not in browser.get("/").text
        assert browser.get(f"/experiments/{a['experiment_id']}").status_code == 404
        assert browser.get(f"/sessions/{a['id']}").status_code == 404
        r = browser.post(f"/sessions/{a['id']}/pause", data={"csrf_token": csrf}, follow_redirects=False)
        assert r.status_code == 404
    with TestClient(app) as viewer:
        viewer.headers["Authorization"] = lab["c"]["vera"].headers["Authorization"]
        page = viewer.get(f"/experiments/{a['experiment_id']}")
        assert page.status_code == 200 and 'id="members"' in page.text
        assert 'id="new-session-form"' not in page.text and 'id="member-form"' not in page.text
        assert viewer.post(f"/experiments/{a['experiment_id']}/dry-run").status_code == 403
