"""What a paired tablet may see: only its own session's current prompt, no condition, no masses."""

from __future__ import annotations

import json
import re
from pathlib import Path

from fastapi.routing import APIRoute

from app.protocols import CHAPTER_REFERENCES_KG
from tests.sessions.helpers import current, make_session, run
from tests.tablet.helpers import Tablet, offer, paired_tablet, started_session

# Routes a tablet (or anyone) may open: the tablet's own, pairing, sign-in and meta.
OPEN_PREFIXES = ("/tablet", "/pair", "/login", "/logout", "/static", "/healthz", "/openapi.json", "/api/v1/auth/")


def _routes(routes, prefix=""):
    """Every APIRoute with its full path (FastAPI keeps included routers nested)."""
    for route in routes:
        if isinstance(route, APIRoute):
            yield prefix + route.path, route
        elif hasattr(route, "original_router"):
            yield from _routes(route.original_router.routes, prefix + route.include_context.prefix)


def test_subject_cookie_is_refused_by_every_experimenter_route(app, api):
    s, t = started_session(api)
    tablet = paired_tablet(app, api, s["id"])
    ids = {
        "session_id": s["id"],
        "trial_id": t["id"],
        "experiment_id": s["experiment_id"],
        "subject_id": s["subject_id"],
    }
    checked = 0
    for full_path, route in _routes(app.routes):
        if full_path == "/" or full_path.startswith(OPEN_PREFIXES):
            continue
        try:
            path = full_path.format(**{k: ids.get(k, 1) for k in route.param_convertors})
        except KeyError:
            continue
        for method in sorted(route.methods - {"HEAD"}):
            r = tablet.client.request(method, path, headers={"X-CSRF-Token": tablet.csrf}, follow_redirects=False)
            assert r.status_code == 403, (method, path, r.status_code, r.text[:200])
            checked += 1
    assert checked >= 15
    # The JSON API names the rule.
    r = tablet.client.get("/api/v1/experiments")
    assert r.status_code == 403 and "experimenter or admin" in r.json()["detail"]
    r = tablet.client.post(
        f"/api/v1/trials/{t['id']}/responses",
        json={"kind": "maneuverability", "value": 2},
        headers={"Idempotency-Key": "x", "X-CSRF-Token": tablet.csrf},
    )
    assert r.status_code == 403


def test_experimenter_credentials_are_not_a_tablet(api):
    make_session(api)
    r = api.get("/tablet/api/state")
    assert r.status_code == 401
    assert api.get("/tablet", follow_redirects=False).headers["location"] == "/pair"


def test_state_never_carries_the_condition_or_a_reference_mass(app, api):
    s, t = started_session(api)
    tablet = paired_tablet(app, api, s["id"])
    state = tablet.state()
    assert state["screen"] == "prompts" and state["trial"] == {
        "id": t["id"],
        "number": 1,
        "of": 2,
        "state": "awaiting_responses",
    }
    kinds = [p["kind"] for p in state["prompts"]]
    assert kinds == ["maneuverability"] + ["weight_judgement"] * 10
    assert [p["reference_label"] for p in state["prompts"][1:]] == list("ABCDEFGHIJ")
    assert all(p["continue_on"] == ["lighter"] for p in state["prompts"][1:])
    assert state["prompts"][1]["question"] == "Is the box heavier than, the same as, or lighter than this reference?"
    assert [c["label"] for c in state["prompts"][0]["choices"]] == [
        "+2 very easy & comfortable",
        "+1 easy & comfortable",
        "0 borderline",
        "-1 uneasy & uncomfortable",
        "-2 very uneasy & uncomfortable",
    ]
    page = tablet.client.get("/tablet").text
    assert "htmx" not in page[: page.index("<body")]  # the tablet runs on tablet.js alone
    assert "/static/js/tablet.js" in page
    page = page[page.index('<div id="tablet"') :]  # the head names vendored files
    for text in (json.dumps(state), page):
        assert "reference_kg" not in text and "condition" not in text and "m1" not in text
        assert t["condition_key"] not in text
        for kg in CHAPTER_REFERENCES_KG:
            assert repr(kg) not in text, kg


def test_a_tablet_cannot_see_or_answer_another_session(app, api):
    a = make_session(api, code="S01", name="A")
    b = make_session(api, code="S02", name="B")
    _, ta = current(api, a["id"])
    _, tb = current(api, b["id"])
    run(api, tb["id"])
    tablet = paired_tablet(app, api, a["id"])
    state = tablet.state()
    assert state["screen"] == "waiting" and state["trial"]["id"] == ta["id"]
    r = tablet.answer({"trial_id": tb["id"], "kind": "maneuverability", "value": 2})
    assert r.status_code == 404
    r = tablet.undo(tb["id"], "k")
    assert r.status_code == 404
    assert api.get(f"/api/v1/trials/{tb['id']}").json()["responses"] == []


def test_tablet_writes_need_the_tablet_csrf_token(app, api):
    s, t = started_session(api)
    tablet = paired_tablet(app, api, s["id"])
    r = tablet.client.post(
        "/tablet/api/answers",
        json={"trial_id": t["id"], "kind": "maneuverability", "value": 2},
        headers={"Idempotency-Key": "k1"},
    )
    assert r.status_code == 403
    tablet.csrf = "0" * 64
    assert tablet.answer({"trial_id": t["id"], "kind": "maneuverability", "value": 2}).status_code == 403


def test_tablet_page_is_its_templates_and_state(app, api):
    s, _t = started_session(api)
    tablet = paired_tablet(app, api, s["id"])
    page = tablet.client.get("/tablet")
    assert page.status_code == 200 and page.headers["vary"] == "HX-Request"
    assert "How easy and comfortable was it to manipulate the box?" in page.text
    assert '<script src="/static/js/tablet.js" defer></script>' in page.text
    # No inline script: the only <script> without src is the JSON data block.
    assert page.text.count("<script") == page.text.count("<script src=") + 1
    assert '<script type="application/json" id="tablet-state">' in page.text
    # One source of the tablet's markup: the screens are <template>s, filled by tablet.js.
    body = page.text[page.text.index('<div id="tablet"') :]
    outside = re.sub(r"<template id=.*?</template>", "", body, flags=re.S)
    assert "tablet-choice" not in outside and "tablet-question" not in outside
    for template in ("screen-prompt", "choice", "choice-weight_judgement", "screen-waiting", "screen-go"):
        assert f'<template id="{template}">' in body, template
    js = (Path(__file__).resolve().parents[2] / "static" / "js" / "tablet.js").read_text()
    assert "createElement" not in js and "innerHTML" not in js
    offer(api, s["id"])  # an experimenter's fresh offer does not disturb the paired tablet
    assert tablet.state()["screen"] == "prompts"
    assert Tablet(app).client.get("/tablet", follow_redirects=False).status_code == 303
