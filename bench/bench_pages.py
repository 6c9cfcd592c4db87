"""Dashboard pages with a complete 10-subject study in the database; the tablet page's weight;
how soon a subject's answer shows on the dashboard.

Targets (issue 4): dashboard pages ≤ 50 ms server time p95; the tablet page ≤ 100 KB
transferred in total (HTML and every asset it loads); an answer on the dashboard ≤ 2 s
after the tap. Server time is measured around in-process ASGI requests (TestClient, no
network), beside the baseline of the same run: ``/healthz``, a route that does nothing.
The study is made through the services (virtual dry runs on the instant simulation).
Environment knobs: BENCH_PAGES_SUBJECTS (default 10), BENCH_PAGES_REPEATS (default 40),
BENCH_PAGES_TAPS (default 10).
"""

from __future__ import annotations

import os
import random
import re
import tempfile
import time
from pathlib import Path

import numpy as np

PASSWORD = "bench-password-123"


def _study(database, n_subjects: int) -> tuple[int, list[int], int, int]:
    """A complete dry-run study of ``n_subjects`` and one open session awaiting its answers."""
    from app.accounts import service as accounts
    from app.dryruns.service import create_dry_run_session, dry_run_session
    from app.experiments import service as experiments
    from app.experiments.schemas import ExperimentCreate
    from app.sessions import service as sessions
    from app.sessions.runner import run_trial_now
    from app.sessions.schemas import SessionCreate
    from app.subjects import service as subjects
    from app.subjects.schemas import Consent, SubjectCreate

    with database.unit_of_work() as db:
        user = accounts.create_user(db, "bench", PASSWORD, "experimenter", actor="bench")
        experiment = experiments.create_experiment(
            db, ExperimentCreate(name="Bench study", preset="rahman2011-exp1"), actor="bench", owner_id=user.id
        )
        experiment_id = experiment.id
    session_ids = []
    for _ in range(n_subjects):
        with database.unit_of_work() as db:
            session_ids.append(create_dry_run_session(db, experiment_id, actor="bench").id)
        dry_run_session(database, session_ids[-1])
    with database.unit_of_work() as db:
        subject = subjects.create_subject(db, SubjectCreate(code="P01", consent=Consent(by="test")), actor="bench")
        live = sessions.create_session(db, experiment_id, SessionCreate(subject_id=subject.id), actor="bench")
        trial = sessions.current_trial(db, live)
        sessions.begin_run(db, trial.id, actor="bench")
        live_id, trial_id = live.id, trial.id
    run_trial_now(database, trial_id)
    return experiment_id, session_ids, live_id, trial_id


def _timed(client, url: str, repeats: int, headers: dict | None = None) -> np.ndarray:
    client.get(url, headers=headers)  # warm the templates and caches
    out = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter()
        r = client.get(url, headers=headers)
        out[i] = (time.perf_counter() - t0) * 1e3
        assert r.status_code in (200, 204), (url, r.status_code)
    return out


def _tablet_weight(client, app, session_id: int) -> tuple[int, int] | None:
    """(bytes of the tablet page and every asset it loads, number of files), or None."""
    from fastapi.testclient import TestClient

    offer = client.post(
        f"/api/v1/sessions/{session_id}/pairing", headers={"X-CSRF-Token": client.cookies.get("assistlab_csrf")}
    )
    if offer.status_code not in (200, 201):
        return None
    tablet = TestClient(app)
    page = tablet.get(offer.json()["url"], follow_redirects=True)
    if page.status_code != 200:
        return None
    total, files = len(page.content), 1
    for asset in sorted(set(re.findall(r'(?:src|href)="(/static/[^"]+)"', page.text))):
        total += len(tablet.get(asset).content)
        files += 1
    return total, files


def _answer_latency(client, trial_id: int, session_id: int, taps: int) -> np.ndarray:
    """Seconds from an answer's POST to the first 1 s dashboard poll that shows it.

    The poll runs as htmx's ``every 1s`` does (1 s after the previous response, with the
    block's digest); each answer is sent at a random moment between two polls.
    """
    headers = {"HX-Request": "true"}
    csrf = {"X-CSRF-Token": client.cookies.get("assistlab_csrf")}
    digest, seen = "", 0
    refs = [0.10, 0.09, 0.08, 0.07, 0.06, 0.05, 0.04, 0.03, 0.02, 0.01]
    bodies = [{"kind": "maneuverability", "value": 1}] + [
        {"kind": "weight_judgement", "reference_kg": r, "judgement": "lighter"} for r in refs
    ]
    rng = random.Random(4)
    out = []

    def poll() -> int:
        nonlocal digest, seen
        r = client.get(f"/sessions/{session_id}", params={"v": digest}, headers=headers)
        if r.status_code == 200:
            digest = r.text.split('"v": "', 1)[1].split('"', 1)[0] if '"v": "' in r.text else ""
            seen = r.text.count("<li data-kind=")
        return seen

    poll()
    for n, body in enumerate(bodies[:taps]):
        next_poll = time.monotonic() + 1.0
        time.sleep(rng.uniform(0.0, 1.0))
        t_tap = time.monotonic()
        r = client.post(
            f"/api/v1/trials/{trial_id}/responses",
            json=body,
            headers={**csrf, "Idempotency-Key": f"bench-{trial_id}-{n}"},
        )
        assert r.status_code == 201, r.text
        while True:
            time.sleep(max(0.0, next_poll - time.monotonic()))
            count = poll()
            next_poll = time.monotonic() + 1.0
            # the trial completes on its last answer: the next slot's (empty) list shows then
            if count > n or body is bodies[-1]:
                out.append(time.monotonic() - t_tap)
                break
    return np.array(out)


def main() -> None:
    """Print the table (markdown)."""
    from fastapi.testclient import TestClient

    from app.config import Settings
    from app.db import Database
    from app.main import create_app
    from app.migrate import upgrade

    n_subjects = int(os.environ.get("BENCH_PAGES_SUBJECTS", "10"))
    repeats = int(os.environ.get("BENCH_PAGES_REPEATS", "40"))
    taps = int(os.environ.get("BENCH_PAGES_TAPS", "10"))
    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{Path(tmp) / 'bench.db'}"
        upgrade(url)
        database = Database(url)
        t0 = time.perf_counter()
        experiment_id, session_ids, live_id, trial_id = _study(database, n_subjects)
        build_s = time.perf_counter() - t0
        settings = Settings(
            database_url=url, environment="test", data_dir=Path(tmp) / "data", secret_key="bench-secret-" + "k" * 40
        )
        app = create_app(settings, database=database)
        with TestClient(app) as client:
            r = client.post("/login", data={"username": "bench", "password": PASSWORD}, follow_redirects=False)
            assert r.status_code == 303, r.text
            done = session_ids[0]
            pages = [
                ("baseline: /healthz", "/healthz", None),
                ("experiments list /", "/", None),
                (f"experiment page ({n_subjects + 1} sessions)", f"/experiments/{experiment_id}", None),
                ("subjects", "/subjects", None),
                ("session runner, complete session (36 trials)", f"/sessions/{done}", None),
                ("session runner, trial awaiting answers", f"/sessions/{live_id}", None),
                ("runner poll fragment (HX-Request)", f"/sessions/{live_id}", {"HX-Request": "true"}),
            ]
            rows = [(name, _timed(client, path, repeats, headers)) for name, path, headers in pages]
            weight = _tablet_weight(client, app, live_id)
            latency = _answer_latency(client, trial_id, live_id, taps)
        database.dispose()

    print(
        f"{os.cpu_count()} CPUs; study: {n_subjects} virtual subjects × 36 trials built in {build_s:.0f} s; "
        f"{repeats} requests a page, in-process ASGI (TestClient), ms\n"
    )
    print("| page | p50 ms | p95 ms | max ms | target p95 ≤ 50 ms |")
    print("|---|---|---|---|---|")
    for name, ms in rows:
        p95 = np.percentile(ms, 95)
        verdict = "baseline" if name.startswith("baseline") else ("met" if p95 <= 50 else "NOT met")
        print(f"| {name} | {np.percentile(ms, 50):.1f} | {p95:.1f} | {ms.max():.1f} | {verdict} |")
    if weight is None:
        print("\ntablet page: not present (no pairing route answered); target ≤ 100 KB not measured")
    else:
        kb = weight[0] / 1024
        print(
            f"\ntablet page: {kb:.1f} KB in {weight[1]} files, uncompressed "
            f"(target ≤ 100 KB: {'met' if kb <= 100 else 'NOT met'})"
        )
    print(
        f"answer → dashboard (1 s poll, {len(latency)} taps): p50 {np.percentile(latency, 50):.2f} s, "
        f"p95 {np.percentile(latency, 95):.2f} s, max {latency.max():.2f} s "
        f"(target ≤ 2 s: {'met' if latency.max() <= 2.0 else 'NOT met'})"
    )


if __name__ == "__main__":
    main()
