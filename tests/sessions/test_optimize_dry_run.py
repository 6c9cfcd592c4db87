"""A virtual dry run of the optimize preset: every trial run and rated, a recommendation per box size."""

from __future__ import annotations

import time

from app.protocols import Protocol, get_preset
from app.responses import optimize
from app.sessions import service as sessions


def test_a_dry_run_of_the_optimize_preset_ends_with_a_recommendation_per_box(api, database):
    e = api.post("/api/v1/experiments", json={"name": "Optimize", "preset": "rahman2011-optimize"})
    assert e.status_code == 201, e.text
    r = api.post(f"/api/v1/experiments/{e.json()['id']}/dry-runs", json={"subjects": 1})
    assert r.status_code == 202, r.text
    body = r.json()
    deadline = time.monotonic() + 900
    while not body["complete"]:
        assert time.monotonic() < deadline, body
        time.sleep(1.0)
        body = api.get(body["poll"]).json()
    (row,) = body["sessions"]
    assert row["status"] == "complete"
    spec = get_preset("rahman2011-optimize").optimize
    protocol = Protocol.model_validate(e.json()["protocol"])
    boxes = [b.name for b in protocol.box_sizes]
    assert row["slots_complete"] == row["n_slots"] == len(boxes) * spec.slots_per_box
    session = api.get(f"/api/v1/sessions/{row['id']}").json()
    trials = session["trials"]
    assert all(t["state"] == "complete" and t["stimulus"]["kind"] == "optimize" for t in trials)
    # The virtual subject rated the setting each trial ran.
    ratings = []
    for t in trials[:: max(1, len(trials) // 8)]:
        detail = api.get(f"/api/v1/trials/{t['id']}").json()
        assert [a["kind"] for a in detail["responses"]] == ["maneuverability"]
        assert detail["provenance"]["model"]["mass_law"]["m1"] == t["stimulus"]["masses"]["m1"]
        ratings.append(detail["responses"][0]["value"])
    with database.unit_of_work(write=False) as db:
        s = sessions.get_session(db, row["id"])
        for box in boxes:
            run = optimize.box_run(db, protocol, s, box)
            assert run.finished and len(run.observations) == spec.budget
            assert run.recommended is not None
            for name, (lo, hi) in spec.ranges.items():
                assert lo <= run.recommended.point[name] <= hi
    arms = [t["stimulus"]["arm"] for t in trials if t["stimulus"]["phase"] == "confirm"]
    assert arms.count("recommended") == arms.count("fixed") == len(boxes) * spec.confirmation.repetitions
