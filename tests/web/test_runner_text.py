"""The session runner writes answers and weights as the tablet does: "+2", "0", "−1", "0.10 kg"."""

from __future__ import annotations

import re

from tests.sessions.helpers import current, make_session, run


def responses_of(html: str) -> list[tuple[str, str]]:
    block = re.search(r'<ul class="responses-list" id="responses">(.*?)</ul>', html, re.S).group(1)
    return re.findall(r"<li [^>]*><span>(.*?)</span><strong>(.*?)</strong></li>", block)


def answer(api, trial_id, body, key):
    r = api.post(f"/api/v1/trials/{trial_id}/responses", json=body, headers={"Idempotency-Key": key})
    assert r.status_code == 201, r.text


def test_answers_and_weights_read_as_on_the_tablet(api):
    session = make_session(api)
    _, trial = current(api, session["id"])
    run(api, trial["id"])
    answer(api, trial["id"], {"kind": "maneuverability", "value": 0}, "t-0")
    page = api.get(f"/sessions/{session['id']}").text
    assert "Hand over reference <strong>A</strong> (0.10 kg)" in page
    answer(api, trial["id"], {"kind": "weight_judgement", "reference_kg": 0.1, "judgement": "lighter"}, "t-1")
    lines = responses_of(api.get(f"/sessions/{session['id']}").text)
    assert lines[0][1].startswith("0 ") and not lines[0][1].startswith("+0"), lines
    assert lines[1][0] == "Reference A (0.10 kg)", lines


def test_negative_ratings_take_the_minus_sign(api):
    session = make_session(api)
    _, trial = current(api, session["id"])
    run(api, trial["id"])
    answer(api, trial["id"], {"kind": "maneuverability", "value": -1}, "neg")
    lines = responses_of(api.get(f"/sessions/{session['id']}").text)
    assert lines[0][1].startswith("\u22121 "), lines
