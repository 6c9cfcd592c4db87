"""Runs trials off the event loop: a worker thread per run, results stored in a job transaction.

The request that starts a run only marks the trial ``running``; once that commits, the
run is handed to this runner. The run touches no database connection while the rig
works, then stores its outcome in one transaction of its own.
"""

from __future__ import annotations

import logging
from concurrent.futures import Future, ThreadPoolExecutor

from app.db import Database
from app.protocols import Protocol

log = logging.getLogger("assistlab.runner")


def run_trial_now(database: Database, trial_id: int) -> None:
    """Run one trial (already marked running) and store its outcome; the job body."""
    from app.experiments.service import get_experiment
    from app.sessions import rig
    from app.sessions import service as sessions

    with database.unit_of_work(write=False) as db:
        trial = sessions.get_trial(db, trial_id)
        session = sessions.get_session(db, trial.session_id)
        experiment = get_experiment(db, session.experiment_id)
        protocol = Protocol.model_validate(experiment.protocol)
        condition, session_seed, rig_profile = dict(trial.condition), session.seed, experiment.rig_profile
    try:
        outcome = rig.execute(protocol, condition, session_seed, rig_profile=rig_profile)
    except Exception as exc:  # a broken rig must fault the trial, not lose it
        log.exception("trial %s: the run failed", trial_id)
        outcome = rig.RunOutcome(None, None, None, {"error": type(exc).__name__}, f"rig error: {exc}")
    with database.unit_of_work(write=True) as db:
        sessions.record_run_outcome(
            db, trial_id, metrics=outcome.metrics, signals=outcome.signals,
            signals_encoding=rig.SIGNALS_ENCODING if outcome.signals is not None else None,
            n_samples=outcome.n_samples, provenance=outcome.provenance, fault=outcome.fault,
        )


class TrialRunner:
    """A small pool of worker threads that run trials for this server process."""

    def __init__(self, database: Database, *, workers: int = 2):
        self.database = database
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="trial-run")
        self._futures: dict[int, Future] = {}

    def submit(self, trial_id: int) -> Future:
        future = self._pool.submit(run_trial_now, self.database, trial_id)
        self._futures[trial_id] = future
        future.add_done_callback(lambda f: self._futures.pop(trial_id, None))
        return future

    def recover(self) -> None:
        """Fault runs left behind by a previous process (see ``reap_stale_runs``)."""
        from app.sessions.service import reap_stale_runs

        try:
            with self.database.unit_of_work(write=True) as db:
                reaped = reap_stale_runs(db)
            if reaped:
                log.warning("faulted %d trial run(s) left running by a previous server process", reaped)
        except Exception:  # a database without tables yet: migrate first; don't crash start-up here
            log.exception("could not check for stale trial runs")

    def shutdown(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=False)
