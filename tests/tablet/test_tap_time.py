"""An offline tablet's answers keep their tap time (``answered_at``), bounded by the trial's times."""

from __future__ import annotations

import datetime as dt
import json

from app.exports import formats
from tests.tablet.helpers import paired_tablet, started_session


def _at(text: str) -> dt.datetime:
    return dt.datetime.fromisoformat(text.replace("Z", "+00:00"))


def test_an_offline_answer_keeps_the_tap_time_and_the_export_carries_it(app, api, database):
    s, t = started_session(api)
    trial = api.get(f"/api/v1/trials/{t['id']}").json()
    ended = _at(trial["ended_at"])
    tapped = ended + dt.timedelta(milliseconds=1)  # tapped offline, uploaded later
    tablet = paired_tablet(app, api, s["id"])
    body = {"trial_id": t["id"], "kind": "maneuverability", "value": 1, "answered_at": tapped.isoformat()}
    assert tablet.answer(body, key="offline-1").status_code == 201
    stored = api.get(f"/api/v1/trials/{t['id']}").json()["responses"][0]
    assert _at(stored["answered_at"]) == tapped
    assert _at(stored["created_at"]) > tapped  # the upload time stays beside it

    doc = json.loads(b"".join(formats.stream(database, s["experiment_id"], "json")))
    exported = doc["sessions"][0]["trials"][0]["responses"][0]
    assert _at(exported["answered_at"]) == tapped


def test_a_tap_time_outside_the_trial_is_kept_within_it(app, api):
    s, t = started_session(api)
    ended = _at(api.get(f"/api/v1/trials/{t['id']}").json()["ended_at"])
    tablet = paired_tablet(app, api, s["id"])
    early = {"trial_id": t["id"], "kind": "maneuverability", "value": 1, "answered_at": "0001-01-01T00:00:00+01:00"}
    assert tablet.answer(early, key="skewed-clock").status_code == 201
    late = {
        "trial_id": t["id"],
        "kind": "weight_judgement",
        "reference_label": "A",
        "judgement": "lighter",
        "answered_at": "9999-12-31T23:59:59-01:00",
    }
    assert tablet.answer(late, key="future-clock").status_code == 201
    first, second = api.get(f"/api/v1/trials/{t['id']}").json()["responses"]
    assert _at(first["answered_at"]) == ended  # not before the run ended
    assert _at(second["answered_at"]) == _at(second["created_at"])  # not after the upload


def test_a_tap_time_without_a_zone_is_refused(app, api):
    s, t = started_session(api)
    tablet = paired_tablet(app, api, s["id"])
    body = {"trial_id": t["id"], "kind": "maneuverability", "value": 1, "answered_at": "2026-12-17T20:00:00"}
    r = tablet.answer(body)
    assert r.status_code == 422 and "answered_at" in r.json()["detail"]
