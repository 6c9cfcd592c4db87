"""Idempotency keys: submits, retries and duplicates leave exactly one response per key."""

from __future__ import annotations

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sqlalchemy import func, select

from app.responses.models import Response
from tests.sessions.helpers import current, make_session, run, small_protocol

RATINGS_ONLY = small_protocol(
    instruments={"maneuverability": True, "performance": {"criteria": ["motion", "safety", "stability"]}}
)

ANSWERS = [
    {"kind": "maneuverability", "value": 1},
    {"kind": "maneuverability", "value": -2},
    {"kind": "performance", "criterion": "motion", "value": 3},
    {"kind": "performance", "criterion": "safety", "value": -1},
    {"kind": "performance", "criterion": "stability", "value": 0},
    {"kind": "performance", "criterion": "safety", "value": 2},
]


def test_replay_same_key_same_payload(api):
    s = make_session(api)
    _, t = current(api, s["id"])
    run(api, t["id"])
    body = {"kind": "maneuverability", "value": 2}
    first = api.post(f"/api/v1/trials/{t['id']}/responses", json=body, headers={"Idempotency-Key": "tap-1"})
    again = api.post(f"/api/v1/trials/{t['id']}/responses", json=body, headers={"Idempotency-Key": "tap-1"})
    assert first.status_code == 201 and again.status_code == 200
    assert again.headers["Idempotent-Replayed"] == "true" and again.json() == first.json()
    other = api.post(
        f"/api/v1/trials/{t['id']}/responses",
        json={"kind": "maneuverability", "value": 1},
        headers={"Idempotency-Key": "tap-1"},
    )
    assert other.status_code == 422 and "Idempotency-Key" in other.json()["detail"]


def test_key_and_body_validation(api):
    s = make_session(api)
    _, t = current(api, s["id"])
    run(api, t["id"])
    url = f"/api/v1/trials/{t['id']}/responses"
    r = api.post(url, json={"kind": "maneuverability", "value": 2})
    assert r.status_code == 422 and "Idempotency-Key is required" in r.json()["detail"]
    cases = [
        ({"kind": "maneuverability", "value": 3}, "value must be <= 2"),
        ({"kind": "maneuverability", "value": "x"}, "value must be an integer"),
        ({"kind": "performance", "criterion": "safety", "value": -4}, "value must be >= -3"),
        ({"kind": "weight_judgement", "reference_kg": 0.05, "judgement": "maybe"}, "judgement must be one of"),
        ({"kind": "weight_estimate", "value_kg": 0}, "value_kg must be > 0"),
        ({"kind": "telepathy"}, "kind must be one of"),
        ({"value": 1}, "kind is required"),
        # rules of the protocol, checked by the service
        ({"kind": "performance", "criterion": "safety", "value": 1}, "performance"),
        ({"kind": "weight_judgement", "reference_kg": 0.05, "judgement": "lighter"}, "reference"),
    ]
    for i, (body, message) in enumerate(cases):
        r = api.post(url, json=body, headers={"Idempotency-Key": f"bad-{i}"})
        assert r.status_code == 422, (body, r.text)
        assert message in r.json()["detail"], (body, r.json())
    assert api.get(f"/api/v1/trials/{t['id']}").json()["responses"] == []


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_random_submits_retries_and_duplicates(api, database, data):
    """Model: a key's first submit decides; later uses replay it (same body) or are 422."""
    n = test_random_submits_retries_and_duplicates.counter = (
        getattr(test_random_submits_retries_and_duplicates, "counter", 0) + 1
    )
    s = make_session(api, protocol=RATINGS_ONLY, code=f"S{n}", name=f"E{n}")
    _, t = current(api, s["id"])
    run(api, t["id"])
    url = f"/api/v1/trials/{t['id']}/responses"
    ops = data.draw(
        st.lists(
            st.tuples(st.sampled_from(["a", "b", "c", "d", "e", "f"]), st.integers(0, len(ANSWERS) - 1)),
            min_size=1,
            max_size=25,
        )
    )
    first: dict[str, tuple[int, dict, int | None]] = {}  # key -> (status, body, response id)
    answered: set[tuple[str, str | None]] = set()
    complete = False
    for key, i in ops:
        body = ANSWERS[i]
        r = api.post(url, json=body, headers={"Idempotency-Key": key})
        if key in first:
            status, first_body, rid = first[key]
            if rid is None:  # the first attempt stored nothing: a fresh attempt
                pass
            elif body == first_body:
                assert r.status_code == 200 and r.json()["id"] == rid
                continue
            else:
                assert r.status_code == 422
                continue
        slot = (body["kind"], body.get("criterion"))
        if complete:
            assert r.status_code == 409, r.text
        elif slot in answered:
            assert r.status_code == 422, r.text
        else:
            assert r.status_code == 201, r.text
            answered.add(slot)
            first[key] = (201, body, r.json()["id"])
            complete = len(answered) == 4
            continue
        first.setdefault(key, (r.status_code, body, None))
    with database.unit_of_work(write=False) as db:
        rows = db.execute(
            select(Response.idempotency_key, func.count())
            .where(Response.trial_id == t["id"])
            .group_by(Response.idempotency_key)
        ).all()
    stored = {k: c for k, c in rows}
    assert all(c == 1 for c in stored.values())
    assert set(stored) == {k for k, (_s, _b, rid) in first.items() if rid is not None}
    state = api.get(f"/api/v1/trials/{t['id']}").json()["state"]
    assert state == ("complete" if complete else "awaiting_responses")


def test_concurrent_duplicates_store_one(app, database):
    """Many threads sending the same key at once: one row, every caller gets its id."""
    from concurrent.futures import ThreadPoolExecutor

    from fastapi.testclient import TestClient

    from tests.conftest import make_user

    token = make_user(database, "bob")
    with TestClient(app) as c:
        c.headers["Authorization"] = f"Bearer {token}"
        s = make_session(c)
        _, t = current(c, s["id"])
        run(c, t["id"])

        def send(_):
            return c.post(
                f"/api/v1/trials/{t['id']}/responses",
                json={"kind": "maneuverability", "value": 1},
                headers={"Idempotency-Key": "same"},
            )

        with ThreadPoolExecutor(8) as pool:
            results = list(pool.map(send, range(16)))
    assert sorted({r.status_code for r in results}) in ([200, 201], [201])
    assert [r.status_code for r in results].count(201) == 1
    assert len({r.json()["id"] for r in results}) == 1
    with database.unit_of_work(write=False) as db:
        assert db.scalar(select(func.count()).select_from(Response)) == 1
