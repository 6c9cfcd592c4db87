"""The background sealer: links committed audit events into the chain, off the request path."""

from __future__ import annotations

import logging
import threading

from app.audit import service
from app.db import Database

log = logging.getLogger("assistlab.audit")


class ChainSealer:
    """One thread per server process; on PostgreSQL one sealer at a time seals (a
    try-lock), the others find nothing to do or skip a turn.

    It wakes when this process commits an event and every ``interval_s`` otherwise (the
    events of other processes: workers, the CLI, the rig's jobs). Woken, it waits
    ``gather_s`` before sealing, so that one short write transaction links every event
    committed meanwhile: under a lab's load a seal per answer doubled the writes, each
    with its own commit flush to disk, for events that reach the chain within
    ``gather_s`` + a seal either way.
    """

    def __init__(self, database: Database, *, interval_s: float = 0.25, gather_s: float = 0.05):
        self.database = database
        self.interval_s = interval_s
        self.gather_s = gather_s
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._skip: set[int] = set()
        self._thread = threading.Thread(target=self._run, name="audit-sealer", daemon=True)

    def start(self) -> None:
        service.on_pending(self._wake.set)
        self._thread.start()

    def seal_once(self) -> int:
        """Seal what is pending now; returns how many events were sealed."""
        with self.database.unit_of_work(write=False) as db:
            if not service.has_pending(db):
                return 0
        with self.database.unit_of_work(write=True) as db:
            return service.seal_pending(db, skip=self._skip)

    def _run(self) -> None:
        while not self._stop.is_set():
            if self._wake.wait(self.interval_s):
                self._stop.wait(self.gather_s)
            self._wake.clear()
            try:
                while self.seal_once() and not self._stop.is_set():
                    pass
            except Exception:  # the database is away or busy: try again on the next turn
                log.exception("audit sealer: sealing failed; retrying")
                self._stop.wait(1.0)

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5)
        try:
            service.remove_listener(self._wake.set)
        except ValueError:
            pass
        try:
            self.seal_once()  # what this process wrote last is in the chain before it exits
        except Exception:
            log.exception("audit sealer: final seal failed; the next sealer will seal those events")
