"""Load benchmark: the real server under a lab's load, then a ramp to saturation (`make bench-load`).

For each backend (SQLite file, then a PostgreSQL database of its own on 127.0.0.1:5432):
a fresh database holding a 10-subject study (and 100 paired tablets of a burst study),
`assistlab serve --workers N` on loopback (2 on SQLite, 4 on PostgreSQL unless --workers), then

- burst: 300 simultaneous requests carrying made-up cookies (401 expected), then 100
  paired tablets polling their state at the same moment (200 expected), while a probe
  asks `/healthz` every 50 ms. Target: no 5xx, every answer within 10 s, `/healthz`
  within 1 s throughout;
- lab load: 50 tablets answering about every 2 s each (Poisson arrivals, one idempotency
  key per prompt, 5 % of arrivals a retry of an earlier answer) and 5 dashboards polling
  the session JSON and the session page every second and running the next trial when
  one completes, for 60 s. Target: answer POST p99 <= 50 ms, no error, nothing lost or
  doubled;
- stress: the same with the total answer rate ramped step by step until the answer
  p99 passes 50 ms or an error appears; the last step within target is the saturation
  rate. CPU time of the server processes, of this load generator and of the whole machine
  is measured per step, to say what limits it. Targets: >= 200 answers/s on PostgreSQL
  (4 workers), >= 100 on SQLite, nothing lost or doubled.

After each phase the database is checked: exactly one row per acknowledged key, none
doubled. The generator is bounded in time and requests and stops by itself; loopback only.
Answers go to the JSON API (POST /api/v1/trials/{id}/responses, bearer token).

Every figure is printed beside the same run's idle baseline (one request at a time).

    python -m bench.load [--quick] [--backend sqlite|postgresql|both] [--workers N] [--lab-seconds 60]
"""

from __future__ import annotations

import argparse
import os
import random
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import httpx

# This process seeds the study and verifies the chain; the server signs it: one audit key.
os.environ.setdefault("ASSISTLAB_AUDIT_KEY", "bench-load-audit-key-" + "a" * 40)

TARGET_P99_MS = 50.0
TARGET_SATURATION = {"sqlite": 100.0, "postgresql": 200.0}  # answers/s within TARGET_P99_MS
DEFAULT_WORKERS = {"sqlite": 2, "postgresql": 4}
N_BURST_UNAUTHENTICATED = 300
N_BURST_TABLETS = 100
HEALTHZ_TARGET_MS = 1000.0
BURST_TIMEOUT_S = 10.0
N_SUBJECTS = 10
N_TABLETS = 50
N_DASHBOARDS = 5
TABLET_INTERVAL_S = 2.0
RETRY_SHARE = 0.05
CRITERIA = [f"c{i:02d}" for i in range(1, 21)]  # 20 criteria + maneuverability: 21 answers a trial
KEY_PREFIX = "load-"
MAX_REQUESTS = 400_000  # a hard bound, whatever the rates
PG_ADMIN_URL = "postgresql+psycopg://postgres@127.0.0.1:5432/postgres"
CLK_TCK = os.sysconf("SC_CLK_TCK")


# -- the study ------------------------------------------------------------------------------


def _protocol() -> dict:
    from app.protocols import get_preset

    doc = get_preset("rahman2011-exp1").model_dump(mode="json")
    doc.update(
        repetitions=3,
        trial_duration_s=0.5,  # 108 slots a session: never runs out
        instruments={"maneuverability": True, "performance": {"criteria": CRITERIA}},
    )
    return doc


def seed_study(url: str, data_dir: Path) -> tuple[str, list[int], list[str]]:
    """Migrate a fresh database and create the experimenter (owner of the experiment), the
    experiment and its 10 sessions, and a burst study of 100 sessions, each with a paired
    tablet; returns the API token, the session ids and the tablets' device tokens."""
    from app.accounts import service as accounts
    from app.config import Settings
    from app.db import Database
    from app.experiments import service as experiments
    from app.experiments.schemas import ExperimentCreate
    from app.migrate import upgrade
    from app.protocols import Protocol
    from app.sessions import service as sessions
    from app.sessions.schemas import SessionCreate
    from app.subjects import service as subjects
    from app.subjects.schemas import Consent, SubjectCreate
    from app.tablet import service as tablets

    upgrade(url)
    db = Database(url)
    settings = Settings(database_url=url, data_dir=data_dir, environment="test")
    try:
        with db.unit_of_work() as s:
            user = accounts.create_user(s, "bench", "bench-password-1", "experimenter", actor="bench")
            _t, token = accounts.create_api_token(s, "bench", name="load", actor="bench")
            protocol = Protocol.model_validate(_protocol())
            e = experiments.create_experiment(
                s, ExperimentCreate(name="Load study", protocol=protocol), actor="bench", owner_id=user.id
            )
            ids = []
            for i in range(N_SUBJECTS):
                subject = subjects.create_subject(
                    s, SubjectCreate(code=f"L{i + 1:02d}", consent=Consent(by="test")), actor="bench"
                )
                ids.append(sessions.create_session(s, e.id, SessionCreate(subject_id=subject.id), actor="bench").id)
            burst = experiments.create_experiment(
                s, ExperimentCreate(name="Burst study", protocol=protocol), actor="bench", owner_id=user.id
            )
            devices = []
            for i in range(N_BURST_TABLETS):
                subject = subjects.create_subject(
                    s, SubjectCreate(code=f"B{i + 1:03d}", consent=Consent(by="test")), actor="bench"
                )
                sid = sessions.create_session(s, burst.id, SessionCreate(subject_id=subject.id), actor="bench").id
                _p, pairing_token, _code = tablets.create_pairing(s, sid, actor="bench")
                _d, device_token = tablets.exchange_token(s, pairing_token, "bench", "127.0.0.1", settings=settings)
                devices.append(device_token)
    finally:
        db.dispose()
    return token, ids, devices


def check_database(url: str, acked: dict[str, tuple[int, int]], prefix: str) -> dict:
    """Exactly one row per acknowledged key; what was stored without an acknowledgement."""
    from sqlalchemy import func, select

    from app.db import Database
    from app.responses.models import Response

    db = Database(url)
    try:
        with db.unit_of_work(write=False) as s:
            rows = s.execute(
                select(Response.session_id, Response.idempotency_key, Response.id, func.count())
                .where(Response.idempotency_key.like(f"{prefix}%"))
                .group_by(Response.session_id, Response.idempotency_key, Response.id)
            ).all()
    finally:
        db.dispose()
    stored: dict[str, list[int]] = defaultdict(list)
    for _sid, key, rid, n in rows:
        stored[key].extend([rid] * n)
    lost = [k for k, (rid, _s) in acked.items() if stored.get(k) != [rid]]
    doubled = [k for k, ids in stored.items() if len(ids) > 1]
    unacked = [k for k in stored if k not in acked]
    return {
        "acked": len(acked),
        "stored": sum(len(v) for v in stored.values()),
        "lost": len(lost),
        "doubled": len(doubled),
        "stored_unacked": len(unacked),
    }


def audit_verify(url: str) -> str:
    """What `assistlab audit verify` says about the database after the load."""
    from app.audit.service import verify
    from app.db import Database

    db = Database(url)
    try:
        with db.unit_of_work(write=False) as s:
            report = verify(s)
    finally:
        db.dispose()
    if not report.ok:
        return f"BROKEN at seq {report.broken_seq}: {report.reason}"
    return f"{report.checked} events, whole ({report.head} sealed, {report.pending} awaiting the sealer)"


# -- the server -----------------------------------------------------------------------------


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """`assistlab serve --workers N` on a free loopback port."""

    def __init__(self, url: str, data_dir: Path, workers: int):
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        env = dict(
            os.environ,
            ASSISTLAB_DATABASE_URL=url,
            ASSISTLAB_DATA_DIR=str(data_dir),
            ASSISTLAB_ENVIRONMENT="test",
            ASSISTLAB_SECRET_KEY="bench-load-secret-" + "k" * 40,
        )
        self.log = open(data_dir / "server.log", "ab")
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "app.cli",
                "serve",
                "--host",
                "127.0.0.1",
                "--port",
                str(self.port),
                "--workers",
                str(workers),
                "--log-level",
                "warning",
            ],
            env=env,
            stdout=self.log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        deadline = time.monotonic() + 600  # 4 workers each load the kernels: minutes on a busy machine
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited: {(data_dir / 'server.log').read_text()[-2000:]}")
            try:
                with urllib.request.urlopen(self.url + "/healthz", timeout=1) as r:
                    if r.status == 200:
                        return
            except OSError:
                time.sleep(0.2)
        self.stop()
        raise RuntimeError(f"server did not start: {(data_dir / 'server.log').read_text()[-2000:]}")

    def pids(self) -> list[int]:
        """The server and every process below it (uvicorn's workers)."""
        children: dict[int, list[int]] = defaultdict(list)
        for entry in os.listdir("/proc"):
            if entry.isdigit():
                try:
                    ppid = int(Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()[1])
                except (OSError, IndexError, ValueError):
                    continue
                children[ppid].append(int(entry))
        out, todo = [], [self.proc.pid]
        while todo:
            pid = todo.pop()
            out.append(pid)
            todo.extend(children.get(pid, []))
        return out

    def cpu_seconds(self) -> float:
        total = 0
        for pid in self.pids():
            try:
                fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
                total += int(fields[11]) + int(fields[12])
            except (OSError, IndexError, ValueError):
                pass
        return total / CLK_TCK

    def stop(self) -> None:
        import signal

        try:
            os.killpg(self.proc.pid, signal.SIGTERM)
            self.proc.wait(timeout=20)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=10)
        self.log.close()


def machine_busy() -> tuple[float, float]:
    """(busy, total) jiffies of all CPUs since boot, from /proc/stat."""
    values = [int(x) for x in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    idle = values[3] + values[4]
    return sum(values) - idle, sum(values)


# -- the load ---------------------------------------------------------------------------------


@dataclass
class Recorder:
    latencies: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))
    errors: Counter = field(default_factory=Counter)
    lock: threading.Lock = field(default_factory=threading.Lock)
    requests: int = 0

    def add(self, endpoint: str, ms: float) -> None:
        with self.lock:
            self.latencies[endpoint].append(ms)
            self.requests += 1

    def error(self, what: str) -> None:
        with self.lock:
            self.errors[what] += 1


class Board:
    """The prompts of one session's current trial, handed out once each to its tablets."""

    def __init__(self, session_id: int):
        self.session_id = session_id
        self.lock = threading.Lock()
        self.trial_id: int | None = None
        self.todo: list[tuple[str, dict]] = []
        self.in_flight = 0
        self.finished = threading.Event()  # the trial's last answer was acknowledged

    def load(self, trial_id: int, todo: list[tuple[str, dict]]) -> None:
        with self.lock:
            if self.trial_id != trial_id:
                self.trial_id, self.todo, self.in_flight = trial_id, todo, 0
                self.finished.clear()

    def take(self) -> tuple[int, str, dict] | None:
        with self.lock:
            if self.trial_id is None or not self.todo:
                return None
            key, body = self.todo.pop(0)
            self.in_flight += 1
            return self.trial_id, key, body

    def give_back(self, trial_id: int, key: str, body: dict) -> None:
        """Not acknowledged: the next tablet retries it with the same key."""
        with self.lock:
            self.in_flight -= 1
            if trial_id == self.trial_id:
                self.todo.insert(0, (key, body))

    def acked(self, trial_id: int) -> None:
        with self.lock:
            self.in_flight -= 1
            if trial_id == self.trial_id and not self.todo and self.in_flight == 0:
                self.finished.set()


def _prompts(prefix: str, trial_id: int, given: set[tuple]) -> list[tuple[str, dict]]:
    bodies = [("m", {"kind": "maneuverability", "value": 1})]
    bodies += [(c, {"kind": "performance", "criterion": c, "value": (i % 7) - 3}) for i, c in enumerate(CRITERIA)]
    return [
        (f"{prefix}t{trial_id}-{name}", body)
        for name, body in bodies
        if (body["kind"], body.get("criterion")) not in given
    ]


class Phase:
    """One measured run: tablets at ``rate`` answers/s in all, dashboards, for ``seconds``."""

    def __init__(
        self,
        base_url: str,
        token: str,
        boards: list[Board],
        *,
        rate: float,
        seconds: float,
        prefix: str,
        acked: dict,
        seed: int,
    ):
        self.base_url, self.token, self.boards = base_url, token, boards
        self.rate, self.seconds, self.prefix, self.acked = rate, seconds, prefix, acked
        self.rec = Recorder()
        self.rng = random.Random(seed)
        self.skipped = 0
        self.answers = 0
        self.stop = threading.Event()

    def client(self) -> httpx.Client:
        # plain HTTP on loopback: no TLS context (building one costs ~20 ms of this
        # process's CPU per client, which at a phase's start would delay every request)
        return httpx.Client(
            verify=False,
            base_url=self.base_url,
            headers={"Authorization": f"Bearer {self.token}"},
            timeout=10.0,
            limits=httpx.Limits(max_connections=4),
        )

    def timed(self, http: httpx.Client, endpoint: str, method: str, url: str, **kw) -> httpx.Response | None:
        if self.rec.requests >= MAX_REQUESTS:
            self.stop.set()
            return None
        t0 = time.perf_counter()
        try:
            r = http.request(method, url, **kw)
        except httpx.HTTPError as exc:
            self.rec.error(f"{endpoint}: {type(exc).__name__}")
            return None
        self.rec.add(endpoint, (time.perf_counter() - t0) * 1000)
        return r

    def tablet(self, index: int, end: float) -> None:
        rng = random.Random(self.rng.random())
        board = self.boards[index % len(self.boards)]
        mine: list[tuple[int, str, dict, int]] = []
        per_tablet = self.rate / N_TABLETS
        next_at = time.monotonic() + rng.expovariate(per_tablet)
        with self.client() as http:
            while not self.stop.is_set():
                now = time.monotonic()
                if next_at >= end:
                    return
                if next_at > now:
                    time.sleep(next_at - now)
                next_at += rng.expovariate(per_tablet)
                if mine and rng.random() < RETRY_SHARE:  # the tablet missed the ack: same key, same body
                    trial_id, key, body, rid = rng.choice(mine)
                    r = self.timed(
                        http,
                        "POST answer (retry)",
                        "POST",
                        f"/api/v1/trials/{trial_id}/responses",
                        json=body,
                        headers={"Idempotency-Key": key},
                    )
                    if r is not None and not (r.status_code == 200 and r.json()["id"] == rid):
                        self.rec.error(f"POST answer (retry): {r.status_code}")
                    continue
                job = board.take()
                if job is None:
                    self.skipped += 1  # nothing to answer right now (the trial is being run)
                    continue
                trial_id, key, body = job
                r = self.timed(
                    http,
                    "POST answer",
                    "POST",
                    f"/api/v1/trials/{trial_id}/responses",
                    json=body,
                    headers={"Idempotency-Key": key},
                )
                if r is not None and r.status_code in (200, 201):
                    rid = r.json()["id"]
                    with self.rec.lock:
                        self.acked[key] = (rid, board.session_id)
                        self.answers += 1
                    mine.append((trial_id, key, body, rid))
                    board.acked(trial_id)
                else:
                    if r is not None:
                        self.rec.error(f"POST answer: {r.status_code} {r.text[:80]}")
                    board.give_back(trial_id, key, body)

    def dashboard(self, index: int, end: float) -> None:
        mine = [b for i, b in enumerate(self.boards) if i % N_DASHBOARDS == index]
        # dashboards opened at different moments: each polls on its own phase of the second
        next_poll = time.monotonic() + index / N_DASHBOARDS
        with self.client() as http:
            while time.monotonic() < next_poll and not self.stop.is_set():
                time.sleep(0.01)
            while not self.stop.is_set() and time.monotonic() < end:
                for board in mine:
                    self.advance(http, board)
                next_poll += 1.0
                while time.monotonic() < min(next_poll, end):
                    if any(b.finished.is_set() for b in mine):  # a trial just completed: run the next now
                        break
                    time.sleep(0.01)

    def advance(self, http: httpx.Client, board: Board) -> None:
        r = self.timed(http, "GET session", "GET", f"/api/v1/sessions/{board.session_id}")
        if r is None or r.status_code != 200:
            if r is not None:
                self.rec.error(f"GET session: {r.status_code}")
            return
        page = self.timed(http, "GET session page", "GET", f"/sessions/{board.session_id}")
        if page is not None and page.status_code != 200:
            self.rec.error(f"GET session page: {page.status_code}")
        s = r.json()
        if s["status"] == "complete":
            return
        live = [t for t in s["trials"] if t["slot"] == s["current_slot"] and not t["superseded"]][-1]
        if live["state"] == "pending":
            run = self.timed(http, "POST run", "POST", f"/api/v1/trials/{live['id']}/run")
            if run is None or run.status_code != 202:
                if run is not None:
                    self.rec.error(f"POST run: {run.status_code}")
                return
        if live["state"] in ("pending", "running"):
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline:
                t = self.timed(http, "GET trial", "GET", f"/api/v1/trials/{live['id']}")
                if t is None or t.status_code != 200 or t.json()["state"] != "running":
                    break
                time.sleep(0.01)
            live = t.json() if t is not None and t.status_code == 200 else live
        if live["state"] == "awaiting_responses" and board.trial_id != live["id"]:
            responses = live.get("responses")
            if responses is None:
                responses = self.timed(http, "GET trial", "GET", f"/api/v1/trials/{live['id']}").json()["responses"]
            given = {(x["kind"], x["criterion"]) for x in responses}
            board.load(live["id"], _prompts(self.prefix, live["id"], given))
        elif live["state"] == "faulted":
            self.rec.error("trial faulted")

    def run(self, server: Server) -> dict:
        end = time.monotonic() + self.seconds
        cpu0, busy0, t0, own0 = server.cpu_seconds(), machine_busy(), time.monotonic(), os.times()
        threads = [threading.Thread(target=self.dashboard, args=(i, end), daemon=True) for i in range(N_DASHBOARDS)]
        threads += [threading.Thread(target=self.tablet, args=(i, end), daemon=True) for i in range(N_TABLETS)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=max(1.0, end - time.monotonic() + 15))
        self.stop.set()
        elapsed = time.monotonic() - t0
        own1, busy1 = os.times(), machine_busy()
        ncpu = os.cpu_count() or 1
        return {
            "elapsed": elapsed,
            "server_cpu": (server.cpu_seconds() - cpu0) / elapsed,  # in cores
            "client_cpu": ((own1.user - own0.user) + (own1.system - own0.system)) / elapsed,
            "machine_busy": (busy1[0] - busy0[0]) / max(1, busy1[1] - busy0[1]) * ncpu,
            "answers": self.answers,
            "skipped": self.skipped,
        }


def warm_up(base_url: str, token: str, boards: list[Board], acked: dict) -> None:
    """Not measured: every worker imports its lazy modules and loads the compiled rig
    kernels on its first run (seconds); then each session's first trial is open."""
    phase = Phase(base_url, token, boards, rate=1, seconds=0, prefix=KEY_PREFIX, acked=acked, seed=0)
    deadline = time.monotonic() + 120
    with phase.client() as http:
        while any(b.trial_id is None for b in boards) and time.monotonic() < deadline:
            for b in boards:
                if b.trial_id is None:
                    phase.advance(http, b)
    for _ in range(8):  # a connection each: the kernel spreads them over the workers
        with phase.client() as http:
            for b in boards:
                http.get(f"/api/v1/sessions/{b.session_id}")
                http.get(f"/sessions/{b.session_id}")


def idle_baseline(base_url: str, token: str, boards: list[Board], acked: dict, n: int = 100) -> dict[str, list[float]]:
    """The same requests one at a time on the idle server, in the same run: what the
    machine gives an answer without any contention (it varies from day to day on a
    shared VM, so the load figures are read beside it)."""
    phase = Phase(base_url, token, boards, rate=1, seconds=0, prefix=KEY_PREFIX, acked=acked, seed=2)
    with phase.client() as http:
        for board in boards:
            for _ in range(3):
                phase.timed(http, "GET /healthz", "GET", "/healthz")
                phase.timed(http, "GET session", "GET", f"/api/v1/sessions/{board.session_id}")
                phase.timed(http, "GET session page", "GET", f"/sessions/{board.session_id}")
        done = 0
        while done < n:
            job = next((j for j in (b.take() for b in boards) if j is not None), None)
            if job is None:
                break
            trial_id, key, body = job
            board = next(b for b in boards if b.trial_id == trial_id)
            r = phase.timed(
                http,
                "POST answer",
                "POST",
                f"/api/v1/trials/{trial_id}/responses",
                json=body,
                headers={"Idempotency-Key": key},
            )
            if r is None or r.status_code not in (200, 201):
                raise RuntimeError(f"idle baseline: POST answer {None if r is None else r.status_code}")
            acked[key] = (r.json()["id"], board.session_id)
            board.acked(trial_id)
            done += 1
    return phase.rec.latencies


# -- the burst ------------------------------------------------------------------------------


class HealthProbe:
    """Asks `/healthz` every 50 ms on a connection of its own while a burst runs."""

    def __init__(self, base_url: str):
        self.base_url = base_url
        self.latencies: list[float] = []
        self.failures: Counter = Counter()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        with httpx.Client(verify=False, base_url=self.base_url, timeout=30.0) as http:
            while not self._stop.is_set():
                t0 = time.perf_counter()
                try:
                    r = http.get("/healthz")
                    if r.status_code != 200:
                        self.failures[str(r.status_code)] += 1
                except httpx.HTTPError as exc:
                    self.failures[type(exc).__name__] += 1
                self.latencies.append((time.perf_counter() - t0) * 1000)
                self._stop.wait(0.05)

    def __enter__(self) -> HealthProbe:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        time.sleep(0.3)  # a few more probes after the burst
        self._stop.set()
        self._thread.join(timeout=35)


def burst(base_url: str, requests: list[tuple[str, dict[str, str], int]]) -> dict:
    """Send every request at the same moment, each on a new connection of its own.

    ``requests``: (path, cookies, expected status). Returns the latencies, the statuses
    that were not the expected one, the count of 5xx, and the /healthz probe meanwhile.
    """
    barrier = threading.Barrier(len(requests) + 1)
    latencies: list[float] = []
    unexpected: Counter = Counter()
    lock = threading.Lock()
    done: list[int] = []

    def one(path: str, cookies: dict[str, str], expected: int) -> None:
        # verify=False: no TLS context (plain HTTP on loopback), ~20 ms of CPU each saved
        with httpx.Client(verify=False, base_url=base_url, cookies=cookies, timeout=BURST_TIMEOUT_S) as http:
            try:
                barrier.wait(timeout=120)
            except threading.BrokenBarrierError:
                return
            t0 = time.perf_counter()
            try:
                status = http.get(path).status_code
            except httpx.HTTPError as exc:
                status = type(exc).__name__
            ms = (time.perf_counter() - t0) * 1000
        with lock:
            done.append(1)
            if isinstance(status, int):
                latencies.append(ms)
            if status != expected:
                unexpected[f"{path} {status}"] += 1

    threads = [threading.Thread(target=one, args=r, daemon=True) for r in requests]
    for t in threads:
        t.start()
    with HealthProbe(base_url) as probe:
        t0 = time.perf_counter()
        try:
            barrier.wait(timeout=120)
        except threading.BrokenBarrierError:  # some client never got ready: those count as unfinished
            pass
        for t in threads:
            t.join(timeout=BURST_TIMEOUT_S + 30)
        elapsed = time.perf_counter() - t0
    five_xx = sum(n for k, n in unexpected.items() if k.rsplit(" ", 1)[1].startswith("5"))
    return {
        "n": len(requests),
        "answered": len(latencies),
        "elapsed": elapsed,
        "latencies": latencies,
        "unexpected": unexpected,
        "unfinished": len(requests) - len(done),
        "5xx": five_xx,
        "healthz": probe.latencies,
        "healthz_failures": probe.failures,
    }


def burst_phase(base_url: str, devices: list[str], out: list[str], backend: str, idle_healthz_p50: float) -> dict:
    """300 made-up cookies at once, then 100 paired tablets polling at once."""
    from app.accounts.security import SESSION_COOKIE
    from app.tablet.security import DEVICE_COOKIE

    fake = [
        ("/api/v1/auth/me", {SESSION_COOKIE: f"made-up-{i}"}, 401)
        if i % 2 == 0
        else ("/tablet/api/state", {DEVICE_COOKIE: f"made-up-{i}"}, 401)
        for i in range(N_BURST_UNAUTHENTICATED)
    ]
    polls = [("/tablet/api/state", {DEVICE_COOKIE: d}, 200) for d in devices]
    rows, worst = [], {"5xx": 0, "unexpected": 0, "healthz_max": 0.0, "slowest": 0.0}
    for name, reqs in (
        (f"{N_BURST_UNAUTHENTICATED} simultaneous made-up cookies (401)", fake),
        (f"{len(polls)} simultaneous tablet polls (200)", polls),
    ):
        r = burst(base_url, reqs)
        lat, hz = r["latencies"], r["healthz"]
        unexpected = ", ".join(f"{k} ×{n}" for k, n in r["unexpected"].most_common(4)) or "none"
        rows.append(
            f"| {name} | {r['answered']}/{r['n']} | {r['elapsed']:.2f} | {pct(lat, 50):.0f} | {pct(lat, 99):.0f} | "
            f"{max(lat, default=float('nan')):.0f} | {r['5xx']} | {unexpected} | {len(hz)} | {pct(hz, 99):.0f} | "
            f"{max(hz, default=float('nan')):.0f} |"
        )
        worst["5xx"] += r["5xx"]
        worst["unexpected"] += sum(r["unexpected"].values()) + r["unfinished"]
        worst["healthz_max"] = max(worst["healthz_max"], max(hz, default=float("inf")))
        worst["slowest"] = max(worst["slowest"], max(lat, default=float("inf")))
    out.append(
        f"### {backend}: burst (all at once, a new connection each; /healthz probed every 50 ms)\n\n"
        "| burst | answered (HTTP) | all done s | p50 ms | p99 ms | max ms | 5xx | not the expected status | "
        "/healthz probes | /healthz p99 ms | /healthz max ms |\n|---|---:|---:|---:|---:|---:|---:|---|---:|---:|---:|\n"
        + "\n".join(rows)
        + f"\n\n/healthz idle p50 of this run: {idle_healthz_p50:.1f} ms; target during a burst: every probe "
        f"within {HEALTHZ_TARGET_MS:.0f} ms, no 5xx, every request answered within {BURST_TIMEOUT_S:.0f} s\n"
    )
    print(out[-1], flush=True)
    return worst


# -- reporting ------------------------------------------------------------------------------


def pct(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    s = sorted(values)
    return s[min(len(s) - 1, max(0, int(round(q / 100 * len(s) + 0.5)) - 1))]


def table(title: str, phase: Phase, stats: dict) -> str:
    lines = [
        f"### {title}",
        "",
        f"{stats['elapsed']:.0f} s; answers acknowledged {stats['answers']} "
        f"({stats['answers'] / stats['elapsed']:.1f}/s, offered {phase.rate:.0f}/s; {stats['skipped']} arrivals "
        f"found no prompt open); CPU: server {stats['server_cpu']:.2f} cores, load generator "
        f"{stats['client_cpu']:.2f}, whole machine {stats['machine_busy']:.2f} of {os.cpu_count()}",
        "",
        "| endpoint | requests | req/s | p50 ms | p95 ms | p99 ms | max ms |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for endpoint in sorted(phase.rec.latencies):
        v = phase.rec.latencies[endpoint]
        lines.append(
            f"| {endpoint} | {len(v)} | {len(v) / stats['elapsed']:.1f} | {pct(v, 50):.1f} | "
            f"{pct(v, 95):.1f} | {pct(v, 99):.1f} | {max(v):.1f} |"
        )
    errors = ", ".join(f"{k} ×{n}" for k, n in phase.rec.errors.most_common()) or "none"
    lines += ["", f"errors: {errors}", ""]
    return "\n".join(lines)


def answer_p99(phase: Phase) -> float:
    return pct(phase.rec.latencies.get("POST answer", []), 99)


def limiting_factor(backend: str, stats: dict, workers: int) -> str:
    ncpu = os.cpu_count() or 1
    if stats["machine_busy"] >= 0.9 * ncpu:
        return (
            f"CPU: the machine was {stats['machine_busy']:.2f}/{ncpu} cores busy (server "
            f"{stats['server_cpu']:.2f}, load generator {stats['client_cpu']:.2f}, the rest other jobs)"
        )
    if stats["server_cpu"] >= 0.85 * min(workers, ncpu):
        return f"CPU of the {workers} server workers ({stats['server_cpu']:.2f} cores)"
    lock = (
        "the SQLite write lock (every write request holds BEGIN IMMEDIATE; writes run one at a time)"
        if backend == "sqlite"
        else "a wait inside the server that is not CPU (row locks, the connection pool)"
    )
    return f"not CPU (machine {stats['machine_busy']:.2f}/{ncpu} cores busy): most likely {lock}"


# -- main -------------------------------------------------------------------------------------


def bench_backend(backend: str, args, out: list[str]) -> dict:
    work = Path(tempfile.mkdtemp(prefix=f"assistlab-load-{backend}-"))
    admin = pg_name = None
    try:
        if backend == "sqlite":
            url = f"sqlite:///{work / 'load.db'}"
        else:
            from sqlalchemy import create_engine, text
            from sqlalchemy.engine import make_url

            pg_name = f"al_bench_load_{os.getpid()}"
            admin = create_engine(PG_ADMIN_URL, isolation_level="AUTOCOMMIT")
            with admin.connect() as conn:
                conn.execute(text(f'CREATE DATABASE "{pg_name}"'))
            url = make_url(PG_ADMIN_URL).set(database=pg_name).render_as_string(hide_password=False)
        token, session_ids, devices = seed_study(url, work)
        workers = args.workers or DEFAULT_WORKERS[backend]
        server = Server(url, work, workers)
        summary = {"backend": backend, "workers": workers}
        try:
            boards = [Board(sid) for sid in session_ids]
            acked: dict[str, tuple[int, int]] = {}  # every acknowledged key of every phase
            warm_up(server.url, token, boards, acked)
            idle = idle_baseline(server.url, token, boards, acked)
            out.append(
                f"### {backend}: idle baseline (same run, one request at a time; {workers} workers)\n\n"
                "| endpoint | requests | p50 ms | p99 ms |\n|---|---:|---:|---:|\n"
                + "\n".join(
                    f"| {ep} | {len(v)} | {pct(v, 50):.1f} | {pct(v, 99):.1f} |" for ep, v in sorted(idle.items())
                )
                + "\n"
            )
            print(out[-1], flush=True)
            summary["idle_p50"] = pct(idle.get("POST answer", []), 50)
            summary["idle_healthz_p50"] = pct(idle.get("GET /healthz", []), 50)
            lab = Phase(
                server.url,
                token,
                boards,
                rate=N_TABLETS / TABLET_INTERVAL_S,
                seconds=args.lab_seconds,
                prefix=KEY_PREFIX,
                acked=acked,
                seed=1,
            )
            stats = lab.run(server)
            check = check_database(url, acked, KEY_PREFIX)
            out.append(table(f"{backend}: lab load (50 tablets, 5 dashboards)", lab, stats))
            out.append(f"database check: {check}\n")
            summary["lab"] = {
                "p99": answer_p99(lab),
                "errors": sum(lab.rec.errors.values()),
                **check,
                "rate": stats["answers"] / stats["elapsed"],
            }
            out.append(
                f"answer p99 under lab load {summary['lab']['p99']:.1f} ms = "
                f"{summary['lab']['p99'] / summary['idle_p50']:.1f}x the idle p50 of this run "
                f"({summary['idle_p50']:.1f} ms); target {TARGET_P99_MS:.0f} ms\n"
            )
            print("\n".join(out[-3:]), flush=True)

            passed, reached = None, None
            for rate in args.ramp:
                step = Phase(
                    server.url,
                    token,
                    boards,
                    rate=rate,
                    seconds=args.step_seconds,
                    prefix=KEY_PREFIX,
                    acked=acked,
                    seed=rate,
                )
                s_stats = step.run(server)
                check = check_database(url, acked, KEY_PREFIX)  # cumulative: nothing earlier lost either
                p99, errors = answer_p99(step), sum(step.rec.errors.values())
                ok = p99 <= TARGET_P99_MS and errors == 0 and check["lost"] == check["doubled"] == 0
                line = (
                    f"| {rate} | {s_stats['answers'] / s_stats['elapsed']:.1f} | "
                    f"{pct(step.rec.latencies.get('POST answer', []), 50):.1f} | {p99:.1f} | {errors} | "
                    f"{check['lost']}/{check['doubled']} | {s_stats['server_cpu']:.2f} | "
                    f"{s_stats['client_cpu']:.2f} | {s_stats['machine_busy']:.2f} | {'ok' if ok else 'over'} |"
                )
                summary.setdefault("ramp", []).append(line)
                print(line, flush=True)
                if ok:
                    passed = (rate, s_stats["answers"] / s_stats["elapsed"], s_stats)
                    summary["saturation"] = passed[1]
                else:
                    reached = (rate, s_stats)
                    break
            if not args.ramp:
                summary["burst"] = burst_phase(server.url, devices, out, backend, summary["idle_healthz_p50"])
                return summary
            out.append(
                f"### {backend}: stress (answer rate ramped, {args.step_seconds:.0f} s a step)\n\n"
                "| offered/s | answers/s | p50 ms | p99 ms | errors | lost/doubled | server CPU | "
                "generator CPU | machine CPU | |\n|---:|---:|---:|---:|---:|---|---:|---:|---:|---|\n"
                + "\n".join(summary.get("ramp", []))
                + "\n"
            )
            if passed:
                out.append(
                    f"saturation ({backend}): {passed[1]:.0f} answers/s within target "
                    f"(offered {passed[0]}/s)"
                    + (
                        f"; at {reached[0]}/s: {limiting_factor(backend, reached[1], workers)}"
                        if reached
                        else "; the ramp ended within target"
                    )
                    + "\n"
                )
            else:
                out.append(
                    f"saturation ({backend}): below the first step; "
                    f"{limiting_factor(backend, reached[1], workers) if reached else ''}\n"
                )
            print(out[-1], flush=True)
            # last: on a server that stalls under a burst, the figures above stay its own
            summary["burst"] = burst_phase(server.url, devices, out, backend, summary["idle_healthz_p50"])
        finally:
            server.stop()
        out.append(f"audit chain after the load ({backend}): {audit_verify(url)}\n")
        print(out[-1], flush=True)
        return summary
    finally:
        if admin is not None:
            from sqlalchemy import text

            with admin.connect() as conn:
                conn.execute(text(f'DROP DATABASE IF EXISTS "{pg_name}" WITH (FORCE)'))
            admin.dispose()
        shutil.rmtree(work, ignore_errors=True)


def targets(summaries: list[dict]) -> tuple[str, list[str]]:
    """The targets of `make bench-load`, each beside the same run's idle baseline."""
    lines = [
        "### targets (each beside the same run's idle baseline)\n",
        "| backend | target | measured | idle baseline (same run) | met |",
        "|---|---|---|---|---|",
    ]
    missed = []

    def row(s: dict, target: str, measured: str, baseline: str, ok: bool) -> None:
        lines.append(
            f"| {s['backend']} ({s['workers']} workers) | {target} | {measured} | {baseline} | {'yes' if ok else 'NO'} |"
        )
        if not ok:
            missed.append(f"{s['backend']}: {target}")

    for s in summaries:
        b, lab = s["burst"], s["lab"]
        hz = f"/healthz p50 {s['idle_healthz_p50']:.1f} ms"
        row(
            s,
            "burst: no 5xx, every request its 401/200",
            f"{b['5xx']} 5xx, {b['unexpected']} other",
            "—",
            b["5xx"] == 0 and b["unexpected"] == 0,
        )
        row(
            s,
            f"burst: /healthz within {HEALTHZ_TARGET_MS:.0f} ms",
            f"max {b['healthz_max']:.0f} ms",
            hz,
            b["healthz_max"] <= HEALTHZ_TARGET_MS,
        )
        row(
            s,
            f"lab load: answer p99 <= {TARGET_P99_MS:.0f} ms",
            f"{lab['p99']:.1f} ms",
            f"answer p50 {s['idle_p50']:.1f} ms",
            lab["p99"] <= TARGET_P99_MS,
        )
        row(
            s,
            "lab load: no error, nothing lost or doubled",
            f"{lab['errors']} errors, {lab['lost']} lost, {lab['doubled']} doubled",
            "—",
            lab["errors"] == lab["lost"] == lab["doubled"] == 0,
        )
        if "ramp" in s:
            sat = s.get("saturation", 0.0)
            goal = TARGET_SATURATION[s["backend"]]
            row(
                s,
                f"saturation >= {goal:.0f} answers/s within p99 {TARGET_P99_MS:.0f} ms",
                f"{sat:.0f} answers/s",
                f"answer p50 {s['idle_p50']:.1f} ms",
                sat >= goal,
            )
    return "\n".join(lines) + "\n", missed


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.load", description=__doc__.splitlines()[0])
    ap.add_argument("--backend", choices=("sqlite", "postgresql", "both"), default="both")
    ap.add_argument("--workers", type=int, default=None, help="server workers (default: 2 on SQLite, 4 on PostgreSQL)")
    ap.add_argument("--lab-seconds", type=float, default=60.0)
    ap.add_argument("--step-seconds", type=float, default=12.0)
    ap.add_argument(
        "--ramp", type=lambda s: [int(x) for x in s.split(",") if x.strip()], default=[25, 50, 100, 150, 200, 300, 400]
    )
    ap.add_argument("--quick", action="store_true", help="5 s phases, a short ramp (development)")
    args = ap.parse_args(argv)
    if args.quick:
        args.lab_seconds, args.step_seconds, args.ramp = 5.0, 4.0, [50, 200]
    out = [f"## Load benchmark ({os.cpu_count()} CPUs; load average before start {os.getloadavg()[0]:.2f})\n"]
    print(out[0], flush=True)
    backends = ("sqlite", "postgresql") if args.backend == "both" else (args.backend,)
    summaries = [bench_backend(b, args, out) for b in backends]
    table_text, missed = targets(summaries)
    out.append(table_text)
    out.append(f"load average at the end: {os.getloadavg()[0]:.2f}\n")
    print("\n\n" + "\n".join(out))
    if missed:
        print("\ntargets missed: " + "; ".join(missed))
    return 1 if missed else 0


if __name__ == "__main__":
    raise SystemExit(main())
