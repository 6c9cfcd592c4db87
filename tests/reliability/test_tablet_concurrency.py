"""A tablet answering while the experimenter writes: no stall, no 500 (the real server, 1 worker).

`app.auth.deps.require_subject` is an ``async def`` that queries the database: on a
write request its first query is SQLite's ``BEGIN IMMEDIATE``, run on the event loop. If
another request holds the write lock at that moment, the loop blocks in SQLite's busy
wait; the holder's commit (the request session's teardown, scheduled by that same loop)
cannot run, so both wait out the 10 s busy timeout and the tablet gets a 500.
"""

from __future__ import annotations

import re
import threading
import time

import httpx
import pytest

from app.accounts import service as accounts
from tests.sessions.helpers import small_protocol
from tests.support.server import LiveServer

CRITERIA = [f"c{i:02d}" for i in range(1, 21)]


def test_tablet_answers_beside_experimenter_writes_never_stall(database, database_url, tmp_path):
    if not database.is_sqlite:
        pytest.skip("the SQLite write lock is what the loop blocks on")
    with database.unit_of_work() as s:
        accounts.create_user(s, "conc", "concurrency-pass-1", "experimenter", actor="test")
        _t, token = accounts.create_api_token(s, "conc", actor="test")
    server = LiveServer(database_url=database_url, data_dir=tmp_path)
    server.start()
    stop = threading.Event()
    writer_errors: list[str] = []
    try:
        api = httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {token}"}, timeout=30)
        doc = small_protocol(instruments={"maneuverability": True, "performance": {"criteria": CRITERIA}})
        e = api.post("/api/v1/experiments", json={"name": "conc", "protocol": doc}).json()
        subject = api.post("/api/v1/subjects", json={"code": "T01", "consent": {"by": "test"}}).json()
        s = api.post(f"/api/v1/experiments/{e['id']}/sessions", json={"subject_id": subject["id"]}).json()
        trial_id = s["trials"][0]["id"]
        assert api.post(f"/api/v1/trials/{trial_id}/run").status_code == 202
        while api.get(f"/api/v1/trials/{trial_id}").json()["state"] == "running":
            time.sleep(0.05)
        offer = api.post(f"/api/v1/sessions/{s['id']}/pairing").json()
        tablet = httpx.Client(base_url=server.url, timeout=30)
        paired = tablet.post("/pair", data={"token": offer["url"].partition("#")[2]})  # the link's confirm button
        assert paired.status_code in (200, 303)
        page = tablet.get("/tablet").text
        csrf = re.search(r'<meta name="tablet-csrf" content="([0-9a-f]+)">', page).group(1)

        def writer(n: int) -> None:
            with httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {token}"}, timeout=30) as w:
                i = 0
                while not stop.is_set():
                    r = w.patch(f"/api/v1/subjects/{subject['id']}", json={"notes": f"w{n}-{i}"})
                    if r.status_code != 200:
                        writer_errors.append(f"{r.status_code} {r.text[:100]}")
                    i += 1

        writers = [threading.Thread(target=writer, args=(n,), daemon=True) for n in range(2)]
        for w in writers:
            w.start()
        slow, failed = [], []
        answers = [{"kind": "maneuverability", "value": 1}] + [
            {"kind": "performance", "criterion": c, "value": 1} for c in CRITERIA
        ]
        # 21 answers, then replays of them (the same write path): up to 300 tablet writes,
        # stopping at the first stall (a stall costs the 10 s busy timeout; 5 s flags one)
        for i in range(300):
            body = answers[i % len(answers)]
            t0 = time.perf_counter()
            try:
                r = tablet.post(
                    "/tablet/api/answers",
                    json=body,
                    headers={"Idempotency-Key": f"tab-{i % len(answers)}", "X-CSRF-Token": csrf},
                )
            except httpx.TransportError as exc:
                failed.append(f"{type(exc).__name__} after {time.perf_counter() - t0:.1f} s")
                break
            elapsed = time.perf_counter() - t0
            if r.status_code >= 500:
                failed.append(f"{r.status_code} after {elapsed:.1f} s")
            elif elapsed > 5.0:
                slow.append(f"answer {i}: {elapsed:.1f} s")
            if failed or slow:
                break
        stop.set()
        for w in writers:
            w.join(timeout=30)
        assert not failed and not slow and not writer_errors, (failed, slow, writer_errors[:3])
    finally:
        stop.set()
        server.kill()
