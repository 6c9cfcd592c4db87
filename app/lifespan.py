"""What each server process starts and stops around its requests: the trial runner and
its lost-run watchdog, the audit chain's sealer, and (when serving) the worker's warm-up;
at start, what imports of processes that died had staged is discarded."""

from __future__ import annotations

import gc
import logging
import sys
from collections.abc import AsyncIterator, Callable
from contextlib import AbstractAsyncContextManager, asynccontextmanager

from fastapi import FastAPI

from app import storage
from app.audit.sealer import ChainSealer
from app.config import Settings
from app.db import Database
from app.exports.importer import discard_stale_imports
from app.power.jobs import PowerJobs
from app.sessions.rig import RigConfig, warm_up
from app.sessions.runner import TrialRunner
from app.web.templating import environment

log = logging.getLogger("assistlab")

SWITCH_INTERVAL_S = 0.001


def prepare_worker() -> None:
    """Warm this worker up before its first request.

    A worker's first trial loads the compiled kernels (about 0.8 s holding the GIL), its
    first page compiles the templates (up to 0.4 s), and a full garbage collection walks
    every object of the imported libraries (50–150 ms); each would stall all of the
    worker's requests, and a write among them would hold the SQLite lock meanwhile.
    ``gc.freeze`` moves what exists after start-up into the permanent generation, so a
    full collection walks only what requests create.

    The interpreter's switch interval is 1 ms (Python's default is 5 ms): the event loop
    thread, which answers every connection, waits that long for the GIL each time it
    asks while request threads hold it, and during a burst of requests it asks often.
    Under a 400-request burst on the 2-core machine the slowest ``/healthz`` went from
    about 1.0-1.5 s to 0.7 s (one run each, a busy machine: an indication, not a bench).
    """
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    seconds = warm_up()
    for name in environment.list_templates(extensions=("html",)):
        environment.get_template(name)
    gc.collect()
    gc.freeze()
    log.info("worker ready: kernels loaded in %.2f s, %d start-up objects frozen", seconds, gc.get_freeze_count())


def lost_run_check_interval_s(settings: Settings) -> float:
    """How often each worker looks for lost trial runs: a third of the grace period
    (ASSISTLAB_STALE_RUN_GRACE_S), between 0.1 and 10 s."""
    return min(10.0, max(0.1, settings.stale_run_grace_s / 3))


def make_lifespan(*, serving: bool) -> Callable[[FastAPI], AbstractAsyncContextManager[None]]:
    """The app's lifespan: start this process's trial runner, stop it at the end.

    It runs on the settings and database the app holds when it starts (``app.state``, set
    by `app.main.bind`), as each request does. ``serving`` (each worker of
    ``assistlab serve``): warm the worker up first.
    """

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        settings: Settings = app.state.settings
        database: Database = app.state.database
        # this lifespan's own runner: a second lifespan of the same app (tests) must not
        # leave the first runner's threads running when it ends
        # `assistlab restore` refuses while a server holds this (and no server starts mid-restore)
        with storage.serving(database.url):
            runner = TrialRunner(database, config=RigConfig.from_settings(settings), data_dir=settings.data_dir)
            outer = getattr(app.state, "runner", None)
            app.state.runner = runner
            runner.recover()
            try:  # an import whose process died before publishing: nothing of it stays
                discard_stale_imports(database, actor="server")
            except Exception:
                log.exception("could not discard the imports of processes that died; the next import will")
            runner.start_watchdog(lost_run_check_interval_s(settings))
            sealer = ChainSealer(database)
            sealer.start()
            power_jobs = PowerJobs(database, scheduler=settings.dask_scheduler, workers=settings.power_workers)
            outer_jobs = getattr(app.state, "power_jobs", None)
            app.state.power_jobs = power_jobs
            if serving:
                prepare_worker()
            try:
                yield
            finally:
                power_jobs.shutdown()
                if getattr(app.state, "power_jobs", None) is power_jobs:
                    app.state.power_jobs = outer_jobs
                runner.shutdown()
                sealer.stop()
                if getattr(app.state, "runner", None) is runner:
                    # no trial is handed to a runner that has stopped: the app gets back the
                    # runner of an outer lifespan, if one is still running, or none (503)
                    app.state.runner = outer

    return lifespan
