"""Runs trials off the event loop: a worker thread per run, results stored in a job transaction.

The request that starts a run only marks the trial ``running``; once that commits, the
run is handed to this runner. The run touches no database connection while the rig
works, then stores its outcome in one transaction of its own.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

from app.db import Database
from app.errors import Unavailable
from app.experiments.service import get_experiment, parsed_protocol
from app.sessions import calibration, fidelity, live, rig, spool
from app.sessions import service as sessions
from app.sessions.rig import RigConfig
from app.sessions.service import has_stale_runs, reap_stale_runs
from sim_backend.trial_runner import StandbyPool

log = logging.getLogger("assistlab.runner")

# Pauses after each failed try to store an outcome (None: the last try); each try may
# itself wait up to the busy timeout for the write turn.
STORE_BACKOFF_S = (0.5, 2.0, None)


def run_trial_now(
    database: Database,
    trial_id: int,
    *,
    config: RigConfig | None = None,
    data_dir: Path | None = None,
    standbys: StandbyPool | None = None,
) -> None:
    """Run one trial (already marked running) and store its outcome; the job body.

    A session with a virtual operator always runs on the instant simulation (a dry run
    should take seconds). On a paced rig, with ``data_dir``, the decimated samples go to
    the trial's live-trace file while it runs (see `app.sessions.live`), and the run takes
    the warm process of ``standbys``, refilled once the trial has ended.
    """

    with database.unit_of_work(write=False) as db:
        trial = sessions.get_trial(db, trial_id)
        session = sessions.get_session(db, trial.session_id)
        experiment = get_experiment(db, session.experiment_id)
        protocol = parsed_protocol(experiment)
        operator, stimulus = session.operator, trial.stimulus
        condition = rig.effective_condition(dict(trial.condition), stimulus)  # an optimize trial's setting
        session_seed, rig_profile = session.seed, experiment.rig_profile
        # the force gain of the sensor, from the session's force calibration for this run
        force_calibration = fidelity.calibration_for(calibration.snapshots(db, session.id), trial.started_at)
    config = config or RigConfig()
    if operator == "virtual":
        config = RigConfig(mode="sim")
    writer = None
    if config.paced and data_dir is not None:
        writer = live.LiveTraceWriter(live.live_path(data_dir, trial_id))
    rendered = stimulus is not None and stimulus.get("comparison") == "rendered"
    # a rendered comparison's two lifts run in a process of their own (no standby for them)
    standby = standbys.take() if standbys is not None and config.paced and not rendered else None
    try:
        if rendered:
            # Two lifts in the one trial: the standard and the comparison the procedure chose.
            outcome = rig.execute_rendered(
                protocol, condition, stimulus, session_seed, rig_profile=rig_profile, config=config, on_samples=writer
            )
        else:
            outcome = rig.execute(
                protocol,
                condition,
                session_seed,
                rig_profile=rig_profile,
                config=config,
                on_samples=writer,
                standby=standby,
            )
    except Exception as exc:  # a broken rig must fault the trial, not lose it
        log.exception(
            "trial %s: the run failed%s",
            trial_id,
            f"; in the trial process:\n{exc.remote_traceback}" if getattr(exc, "remote_traceback", None) else "",
        )
        outcome = rig.RunOutcome(
            None, None, None, {"error": type(exc).__name__, "rig_mode": config.mode}, f"rig error: {exc}"
        )
    finally:
        if writer is not None:
            writer.close()
        if standby is not None and standbys is not None:
            standbys.refill()  # the next trial's process, started now the rig is idle
    fields = {
        "fidelity": _fidelity(trial_id, protocol, condition, stimulus, outcome, force_calibration),
        "metrics": outcome.metrics,
        "signals": outcome.signals,
        "signals_encoding": rig.SIGNALS_ENCODING if outcome.signals is not None else None,
        "n_samples": outcome.n_samples,
        "provenance": outcome.provenance,
        "fault": outcome.fault,
    }
    stored = store_outcome(database, trial_id, fields)
    if writer is not None and stored:
        # Stored now: streams read the signal from the database from here on.
        live.remove(writer.path)


def _fidelity(
    trial_id: int, protocol, condition, stimulus, outcome: rig.RunOutcome, force_calibration
) -> dict[str, Any] | None:
    """The run's fidelity record (before the write transaction: it is CPU work); a failed
    check leaves the trial without one (``assistlab fidelity`` fills it in)."""
    try:
        return fidelity.check_outcome(protocol, condition, stimulus, outcome, force_calibration)
    except Exception:  # the run's outcome must be stored whatever the check does
        log.exception("trial %s: the stimulus-fidelity check failed", trial_id)
        return None


def _record(database: Database, trial_id: int, fields: dict[str, Any]) -> None:
    with database.unit_of_work(write=True) as db:
        sessions.record_run_outcome(db, trial_id, **fields)


def store_outcome(database: Database, trial_id: int, fields: dict[str, Any]) -> bool:
    """Store a finished run's outcome; True once stored, False if it waits in the spool.

    The outcome goes to the spool (`app.sessions.spool`) first, so a process killed now
    loses nothing; then a try per pause of `STORE_BACKOFF_S`. One that still fails
    (no write turn within the busy timeout, the database down) is logged and left in the
    spool, which the lost-run watchdog stores as soon as the database takes writes.
    """
    try:
        spooled = spool.save(trial_id, fields)
    except OSError:  # a full or read-only disk: still try the database
        log.exception("trial %s: the outcome could not be spooled to %s", trial_id, spool.directory())
        spooled = False
    if not spooled:
        log.warning("trial %s: the outcome is not spooled (no spool here): it must be stored now", trial_id)
    for attempt, pause in enumerate(STORE_BACKOFF_S, start=1):
        try:
            _record(database, trial_id, fields)
        except Exception:
            log.exception("trial %s: storing the run's outcome failed (attempt %d)", trial_id, attempt)
            if pause is not None:
                time.sleep(pause)
            continue
        spool.remove(trial_id)
        return True
    if spooled:
        log.error("trial %s: the outcome stays in %s until the database accepts writes", trial_id, spool.directory())
    else:
        raise RuntimeError(f"trial {trial_id}: the run's outcome could not be stored and there is no spool")
    return False


def store_spooled(database: Database) -> int:
    """Store every outcome waiting in the spool; returns how many were stored."""
    return spool.flush(lambda trial_id, fields: _record(database, trial_id, fields))


class TrialRunner:
    """A small pool of worker threads that run trials for this server process."""

    def __init__(
        self, database: Database, *, workers: int = 2, config: RigConfig | None = None, data_dir: Path | None = None
    ):
        self.database = database
        self.config = config or RigConfig()
        self.data_dir = data_dir
        spool.configure(data_dir)
        # A paced rig's trials start in a process warmed before Run (the first sample then
        # arrives within tens of milliseconds, not after a second or more of start-up).
        self.standbys = StandbyPool() if self.config.paced else None
        if self.standbys is not None:
            self.standbys.refill()
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="trial-run")
        self._futures: dict[int, Future] = {}
        self._dry_runs: dict[int, Callable[[Database, int], None]] = {}  # queued or running
        self._dry_queue: queue.Queue[tuple[int, Callable[[Database, int], None]]] = queue.Queue()
        self._dry_worker: threading.Thread | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._watchdog: threading.Thread | None = None

    def submit(self, trial_id: int) -> Future:
        future = self._pool.submit(
            run_trial_now,
            self.database,
            trial_id,
            config=self.config,
            data_dir=self.data_dir,
            standbys=self.standbys,
        )
        self._futures[trial_id] = future
        future.add_done_callback(lambda f: self._done(trial_id, f))
        return future

    def _done(self, trial_id: int, future: Future) -> None:
        self._futures.pop(trial_id, None)
        if not future.cancelled() and (exc := future.exception()) is not None:
            # nobody else reads this future: the failure must at least be in the log
            log.error("trial %s: the run job failed", trial_id, exc_info=exc)

    def start_dry_run(self, session_id: int, job: Callable[[Database, int], None]) -> bool:
        """Queue a virtual session's run to its end, ``job(database, session_id)``
        (`app.dryruns.service.dry_run_session`); False if it is already queued or running here.

        One background thread runs the queued dry runs one after another: each takes a
        write turn per trial and per answer, and several at once (a batch of virtual
        subjects) would keep a person's requests waiting for the database.
        """
        with self._lock:
            if session_id in self._dry_runs:
                return False
            self._dry_runs[session_id] = job
            if self._dry_worker is None or not self._dry_worker.is_alive():
                self._dry_worker = threading.Thread(target=self._dry_loop, name="dry-runs", daemon=True)
                self._dry_worker.start()
        self._dry_queue.put((session_id, job))
        return True

    def _dry_loop(self) -> None:
        while not self._stop.is_set():
            try:
                session_id, job = self._dry_queue.get(timeout=0.5)
            except queue.Empty:
                continue
            try:
                job(self.database, session_id)
            except Exception:
                log.exception("session %s: the dry run stopped", session_id)
            finally:
                with self._lock:
                    self._dry_runs.pop(session_id, None)

    def dry_run_active(self, session_id: int) -> bool:
        """True while this process has the session's dry run queued or running."""
        with self._lock:
            return session_id in self._dry_runs

    def recover(self) -> None:
        """At start-up: store the outcomes a previous process spooled, then fault runs left
        behind (`check_lost_runs`)."""
        try:
            self.check_lost_runs()
        except Exception:  # a database without tables yet: migrate first; don't crash start-up here
            log.exception("could not check for stale trial runs")

    def check_lost_runs(self) -> int:
        """Fault runs that can no longer be going (``reap_stale_runs``); returns how many.

        Outcomes waiting in the spool are stored first: their trials are not lost. A read
        then, so the usual answer (nothing is lost) takes no write turn.
        """
        if spool.spooled_trial_ids():
            store_spooled(self.database)

        with self.database.unit_of_work(write=False) as db:
            if not has_stale_runs(db):
                return 0
        with self.database.unit_of_work(write=True) as db:
            reaped = reap_stale_runs(db)
        if reaped:
            log.warning("faulted %d lost trial run(s): past their planned end and the grace period", reaped)
        return reaped

    def start_watchdog(self, interval_s: float) -> None:
        """Check for lost runs every ``interval_s`` until `shutdown`.

        Without it, a run lost while the server kept going, or lost shortly before a
        restart (so not yet stale when `recover` ran), would show "running" until the
        next restart: the runner page offers no action on a running trial.
        """

        def loop() -> None:
            failing = None  # a database that stays down is logged once, not every interval
            while not self._stop.wait(interval_s):
                try:
                    self.check_lost_runs()
                    failing = None
                except Exception as exc:  # keep watching; the next check may succeed
                    if repr(exc) != failing:
                        log.exception("could not check for lost trial runs")
                    failing = repr(exc)

        self._watchdog = threading.Thread(target=loop, name="lost-run-watchdog", daemon=True)
        self._watchdog.start()

    @property
    def watchdog_alive(self) -> bool:
        return self._watchdog is not None and self._watchdog.is_alive()

    def shutdown(self) -> None:
        self._stop.set()
        if self.standbys is not None:
            self.standbys.close()
        if self._watchdog is not None:
            self._watchdog.join(timeout=5)
        self._pool.shutdown(wait=True, cancel_futures=False)


def runner_of(app) -> TrialRunner:
    """The app's trial runner, started by its lifespan; `Unavailable` (503) if there is none.

    ``assistlab serve`` always runs the lifespan; an app mounted without it (``uvicorn
    --lifespan off``, a test client used outside its ``with`` block) cannot run trials.
    """
    runner = getattr(app.state, "runner", None)
    if runner is None:
        raise Unavailable(
            "trials cannot run: the server's trial runner is not started "
            "(the app's lifespan did not run; `assistlab serve` runs it)"
        )
    return runner
