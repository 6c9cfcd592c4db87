"""Finished runs' outcomes on disk until the database has stored them: an outcome is never lost.

A run's outcome (metrics, samples, provenance or fault) is written to
``DATA_DIR/outcomes/trial-<id>.json`` (0600, written whole then renamed into place) as
soon as the run ends, before it is stored; the file is removed once its transaction has
committed. When the database cannot take it (no write turn within the busy timeout, the
server down, a killed process), the file stays: the runner retries with backoff, every
worker's lost-run watchdog stores what is spooled before it looks for lost runs, and so
does a server at start-up. A trial with a spooled outcome is never faulted as lost.
Every failure to store is logged.
"""

from __future__ import annotations

import base64
import json
import logging
import os
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

from app import storage

log = logging.getLogger("assistlab.runner")

_NAME = re.compile(r"^trial-(\d+)\.json$")
_directory: Path | None = None


def configure(data_dir: Path | None) -> None:
    """Spool under ``data_dir/outcomes`` in this process (set by the trial runner at start-up)."""
    global _directory
    _directory = None if data_dir is None else Path(data_dir) / "outcomes"


def directory() -> Path | None:
    return _directory


def _path(trial_id: int) -> Path:
    assert _directory is not None
    return _directory / f"trial-{trial_id}.json"


def save(trial_id: int, outcome: dict[str, Any]) -> bool:
    """Write ``outcome`` (the keyword arguments of `record_run_outcome`) for ``trial_id``; False without a spool."""
    if _directory is None:
        return False
    _directory.mkdir(parents=True, exist_ok=True, mode=0o700)
    body = dict(outcome)
    if body.get("signals") is not None:
        body["signals"] = base64.b64encode(body["signals"]).decode("ascii")
    final = _path(trial_id)
    partial = final.with_name(final.name + f".{os.getpid()}.partial")
    partial.unlink(missing_ok=True)
    storage.create_private(partial)
    with open(partial, "w", encoding="utf-8") as f:
        json.dump({"trial_id": trial_id, "outcome": body}, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(partial, final)
    return True


def load(trial_id: int) -> dict[str, Any] | None:
    """The spooled outcome of ``trial_id``, or None if there is none (or it was stored meanwhile)."""
    if _directory is None:
        return None
    try:
        body = json.loads(_path(trial_id).read_text(encoding="utf-8"))["outcome"]
    except FileNotFoundError:
        return None
    if body.get("signals") is not None:
        body["signals"] = base64.b64decode(body["signals"])
    return body


def remove(trial_id: int) -> None:
    if _directory is not None:
        _path(trial_id).unlink(missing_ok=True)


def spooled_trial_ids() -> set[int]:
    """Trials whose outcome waits in the spool (of every process using this data directory)."""
    if _directory is None:
        return set()
    try:
        names = os.listdir(_directory)
    except FileNotFoundError:
        return set()
    return {int(m.group(1)) for name in names if (m := _NAME.match(name))}


def flush(store: Callable[[int, dict[str, Any]], None]) -> int:
    """Store every spooled outcome with ``store(trial_id, outcome)``; returns how many were stored.

    A file is removed only after ``store`` returned (its transaction committed); a
    failure is logged and the file kept for the next try.
    """
    stored = 0
    for trial_id in sorted(spooled_trial_ids()):
        outcome = load(trial_id)
        if outcome is None:
            continue
        try:
            store(trial_id, outcome)
        except Exception:
            log.exception("trial %s: its spooled outcome could not be stored yet; kept in %s", trial_id, _directory)
            continue
        remove(trial_id)
        stored += 1
    if stored:
        log.warning("stored %d spooled trial outcome(s)", stored)
    return stored
