"""Live traces: a running trial's decimated samples in a file any server process can stream.

The worker thread that drives the rig appends one JSON line per chunk to
``DATA_DIR/live/<trial_id>.jsonl``; the dashboard's server-sent-events stream (in this
process or another worker) tails that file while the trial is ``running``, then sends
the stored signal, so a reload or a restart shows the whole trace from the database.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

# Every 10th sample: 100 points a second at 1 kHz, enough for a chart 1000 px wide.
DECIMATE = 10
# What the chart draws: load force, displacement, velocity (and their time base).
TRACE_SIGNALS = ("t", "force", "x", "v")


def live_dir(data_dir: Path) -> Path:
    return Path(data_dir) / "live"


def live_path(data_dir: Path, trial_id: int) -> Path:
    return live_dir(data_dir) / f"{int(trial_id)}.jsonl"


def _finite(values: list[float]) -> list[float | None]:
    return [round(v, 6) if math.isfinite(v) else None for v in values]


class LiveTraceWriter:
    """``on_samples`` callback: append every `DECIMATE`-th sample of each chunk to the file."""

    def __init__(self, path: Path, *, every: int = DECIMATE):
        self.path = Path(path)
        self.every = every
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "w", encoding="utf-8")

    def __call__(self, chunk: Any) -> None:
        n = len(chunk.signals["t"])
        first = (-chunk.start) % self.every  # keep sample indices on the global grid
        if first >= n:
            return
        picked = {
            name: _finite(np.asarray(chunk.signals[name][first :: self.every]).tolist()) for name in TRACE_SIGNALS
        }
        self._file.write(json.dumps(picked, separators=(",", ":")) + "\n")
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def is_live(data_dir: Path | None, trial_id: int) -> bool:
    """Whether the rig of a running trial has sent its first samples (its live trace has a line)."""
    if data_dir is None:
        return False
    try:
        return live_path(data_dir, trial_id).stat().st_size > 0
    except FileNotFoundError:
        return False


def read_from(path: Path, offset: int) -> tuple[list[str], int]:
    """Complete lines written since ``offset`` and the offset after them (a missing file: none)."""
    try:
        with open(path, "rb") as f:
            f.seek(offset)
            data = f.read()
    except FileNotFoundError:
        return [], offset
    end = data.rfind(b"\n")
    if end < 0:
        return [], offset
    lines = data[: end + 1].decode("utf-8").splitlines()
    return [line for line in lines if line], offset + end + 1


def stored_trace(signals: dict[str, np.ndarray], *, every: int = DECIMATE) -> dict[str, list[float | None]]:
    """The decimated chart series of a stored recording (``rig.decode_signals`` output)."""
    return {name: _finite(np.asarray(signals[name][::every], dtype=np.float64).tolist()) for name in TRACE_SIGNALS}


def remove(path: Path) -> None:
    try:
        path.unlink()
    except FileNotFoundError:
        pass
