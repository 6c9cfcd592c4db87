"""A burst of clients at once, through the real server: every request gets its answer, none a 5xx,
and ``/healthz`` answers within a second throughout.

The bursts a lab meets: anyone on the network sending a made-up cookie (no credentials
needed), and every paired tablet polling at the same moment after a Wi-Fi drop, each
poll due to stamp its device's last-seen time. A request that held a pooled connection
while it waited for a thread-pool slot or a second connection deadlocked the pool: the
requests stalled until the pool timeout and most then got a 500.
"""

from __future__ import annotations

import datetime as dt
import json
import subprocess
import sys
import threading
import time

import httpx
from sqlalchemy import update

from app.accounts import security
from app.accounts import service as accounts
from app.db import Database, utcnow
from app.experiments import service as experiments
from app.experiments.schemas import ExperimentCreate
from app.protocols import Protocol
from app.sessions import service as sessions
from app.sessions.schemas import SessionCreate
from app.subjects import service as subjects
from app.subjects.schemas import Consent, SubjectCreate
from app.tablet import service as tablets
from app.tablet.models import TabletDevice
from app.tablet.security import DEVICE_COOKIE
from tests.sessions.helpers import small_protocol
from tests.support.server import LiveServer

ANONYMOUS = 300
TABLETS = 100
HEALTHZ_LIMIT_S = 1.0
IDLE_S = 15.0


def _seed_tablets(database_url: str, n: int) -> list[str]:
    """``n`` sessions, each with a paired tablet whose last-seen stamp is due; their device cookies."""
    db = Database(database_url)
    tokens = []
    try:
        with db.unit_of_work() as s:
            user = accounts.create_user(s, "burst", "burst-test-password", "experimenter", actor="test")
            e = experiments.create_experiment(
                s,
                ExperimentCreate(name="burst", protocol=Protocol.model_validate(small_protocol())),
                actor="burst",
                owner_id=user.id,
            )
            for i in range(n):
                subject = subjects.create_subject(
                    s, SubjectCreate(code=f"B{i:03d}", consent=Consent(by="test")), actor="test"
                )
                session = sessions.create_session(s, e.id, SessionCreate(subject_id=subject.id), actor="test")
                _p, url_token, _code = tablets.create_pairing(s, session.id, actor="burst")
                _device, device_token = tablets.exchange_token(s, url_token, "burst-test", f"10.0.{i // 250}.{i % 250}")
                tokens.append(device_token)
        with db.unit_of_work() as s:
            s.execute(update(TabletDevice).values(last_seen_at=utcnow() - dt.timedelta(minutes=1)))
    finally:
        db.dispose()
    return tokens


class HealthWatch(threading.Thread):
    """GET /healthz every 50 ms until stopped; keeps each answer's status and latency."""

    def __init__(self, url: str):
        super().__init__(daemon=True)
        self.url = url
        self.stop = threading.Event()
        self.samples: list[tuple[int | str, float]] = []

    def run(self) -> None:
        with httpx.Client(base_url=self.url, timeout=30) as http:
            while not self.stop.is_set():
                t0 = time.perf_counter()
                try:
                    status: int | str = http.get("/healthz").status_code
                except httpx.TransportError as exc:
                    status = repr(exc)
                self.samples.append((status, time.perf_counter() - t0))
                self.stop.wait(0.05)


# The burst is sent from a process of its own, all requests at once from one event loop:
# 300 client threads in this process would compete for its GIL with the health watch and
# make the watch's own latency the measure.
BURST = """
import asyncio, json, sys
import httpx

async def main(url, path, cookies):
    limits = httpx.Limits(max_connections=None, max_keepalive_connections=None)
    async with httpx.AsyncClient(base_url=url, timeout=60, limits=limits) as http:
        async def one(jar):
            try:
                cookie = "; ".join(f"{k}={v}" for k, v in jar.items())
                return (await http.get(path, headers={"Cookie": cookie})).status_code
            except httpx.TransportError as exc:
                return repr(exc)
        return await asyncio.gather(*(one(jar) for jar in cookies))

url, path = sys.argv[1], sys.argv[2]
print(json.dumps(asyncio.run(main(url, path, json.load(sys.stdin)))))
"""


def _bursts(url: str, *bursts: tuple[str, list[dict[str, str]]]) -> list[list[int | str]]:
    """Each burst (a path, one request per cookie jar) from its own process, all at once; their statuses."""
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", BURST, url, path],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for path, _ in bursts
    ]
    for proc, (_, cookies) in zip(procs, bursts, strict=True):
        proc.stdin.write(json.dumps(cookies))
        proc.stdin.close()
    results = []
    for proc in procs:
        out, err = proc.stdout.read(), proc.stderr.read()
        assert proc.wait(timeout=180) == 0, err
        results.append(json.loads(out))
    return results


def test_bursts_get_their_answers_and_healthz_stays_quick(database_url, tmp_path):
    t0 = time.monotonic()
    device_tokens = _seed_tablets(database_url, TABLETS)
    print(f"seeded in {time.monotonic() - t0:.1f} s")
    server = LiveServer(database_url=database_url, data_dir=tmp_path)
    watch = HealthWatch(server.url)
    idle = HealthWatch("")
    try:
        server.start(timeout=180)
        idle.url = server.url
        idle.start()  # the idle server's own latency on this machine, now
        time.sleep(IDLE_S)
        idle.stop.set()
        idle.join(timeout=30)
        watch.start()
        made_up = [{security.SESSION_COOKIE: f"made-up-{i}"} for i in range(ANONYMOUS)]
        tablets = [{DEVICE_COOKIE: t} for t in device_tokens]
        (anonymous,) = _bursts(server.url, ("/api/v1/auth/me", made_up))
        (polls,) = _bursts(server.url, ("/tablet/api/state", tablets))
        # and both at once
        both = _bursts(server.url, ("/api/v1/auth/me", made_up), ("/tablet/api/state", tablets))
        print(f"bursts done {time.monotonic() - t0:.1f} s after the start")
    finally:
        watch.stop.set()
        if watch.is_alive():
            watch.join(timeout=30)
        idle.stop.set()
        log = server.log_path.read_text() if server.log_path else ""
        server.kill()
    assert anonymous == [401] * ANONYMOUS, {s: anonymous.count(s) for s in set(anonymous)}
    assert polls == [200] * TABLETS, {s: polls.count(s) for s in set(polls)}
    assert both == [[401] * ANONYMOUS, [200] * TABLETS], [{s: b.count(s) for s in set(b)} for b in both]
    assert "QueuePool limit" not in log
    assert watch.samples, "healthz was never asked"
    statuses = {s for s, _ in watch.samples}
    slowest = max(t for _, t in watch.samples)
    idle_slowest = max(t for _, t in idle.samples)
    ranked = sorted(t for _, t in watch.samples)
    print(
        f"healthz during the bursts: {len(ranked)} asked, median {ranked[len(ranked) // 2]:.3f} s, "
        f"slowest {slowest:.3f} s; idle before them: slowest {idle_slowest:.3f} s of {len(idle.samples)}"
    )
    assert statuses == {200} and {s for s, _ in idle.samples} == {200}, statuses
    # Within a second throughout, beside the idle server's own slowest answer on this
    # machine at this moment (a machine busy with other work delays any process).
    assert slowest < HEALTHZ_LIMIT_S + idle_slowest, (
        f"/healthz took {slowest:.2f} s during the bursts ({len(watch.samples)} asked); "
        f"{idle_slowest:.2f} s at most when idle"
    )

    # the polls stamped their devices' last-seen time
    db = Database(database_url)
    try:
        with db.unit_of_work(write=False) as s:
            stamped = s.query(TabletDevice).filter(TabletDevice.last_seen_at > utcnow() - dt.timedelta(seconds=50))
            assert stamped.count() == TABLETS
    finally:
        db.dispose()
