"""Power jobs of this server process: one background thread per running analysis."""

from __future__ import annotations

import logging
import threading

from app.db import Database
from app.errors import Unavailable
from app.power.service import run_job

log = logging.getLogger("assistlab.power")


class PowerJobs:
    """Starts `app.power.service.run_job` in a thread; `shutdown` cancels what still runs."""

    def __init__(self, database: Database, *, scheduler: str | None = None, workers: int | None = None):
        self.database = database
        self.scheduler = scheduler
        self.workers = workers
        self._threads: dict[int, threading.Thread] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()

    def start(self, run_id: int) -> None:
        def body() -> None:
            try:
                run_job(
                    self.database, run_id, scheduler=self.scheduler, workers=self.workers, stopping=self._stop.is_set
                )
            finally:
                with self._lock:
                    self._threads.pop(run_id, None)

        with self._lock:
            thread = threading.Thread(target=body, name=f"power-{run_id}", daemon=True)
            self._threads[run_id] = thread
        thread.start()

    def active(self) -> list[int]:
        with self._lock:
            return sorted(self._threads)

    def shutdown(self, timeout: float = 30.0) -> None:
        self._stop.set()
        with self._lock:
            threads = list(self._threads.values())
        for thread in threads:
            thread.join(timeout=timeout)


def jobs_of(app) -> PowerJobs:
    """The app's power jobs, started by its lifespan; `Unavailable` (503) without one."""
    jobs = getattr(app.state, "power_jobs", None)
    if jobs is None:
        raise Unavailable("power analyses cannot run: the server's lifespan did not start its job runner")
    return jobs
