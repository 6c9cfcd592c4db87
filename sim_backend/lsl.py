"""Lab Streaming Layer outlets, so other lab equipment records in sync with a trial.

Optional: needs ``pylsl`` (the ``lsl`` extra, which bundles liblsl); it is imported
when outlets are made, and its absence raises `LslUnavailable` with the fix.

Four streams, each named ``{name}-{what}`` with source id ``{source_id}-{what}``:

========  ==========  ========  =====  ==================================================
what      type        unit      rate   channel
========  ==========  ========  =====  ==================================================
Force     Force       N         1000   load force f_k
Position  Position    m         1000   slider position x_k (encoder)
Command   Velocity    m/s       1000   commanded velocity vc_k
Markers   Markers     —         irreg  "trial_start {json}", "trial_end {json}", "fault ..."
========  ==========  ========  =====  ==================================================

Time stamps are each sample's read time on LSL's clock (`pylsl.local_clock`, the same
monotonic clock as `time.perf_counter` on Linux; the offset is measured once).
"""

from __future__ import annotations

import json
import socket
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__all__ = ["LslUnavailable", "LslOutlets", "STREAMS", "import_pylsl"]

STREAMS = (("Force", "Force", "N"), ("Position", "Position", "m"), ("Command", "Velocity", "m/s"))


class LslUnavailable(RuntimeError):
    """pylsl (liblsl) is not installed or could not load."""


def import_pylsl() -> Any:
    """Import pylsl or raise `LslUnavailable` saying how to install it.

    Returns
    -------
    module
        pylsl.
    """
    try:
        import pylsl  # noqa: PLC0415 (optional dependency, imported on use)
    except (ImportError, OSError, RuntimeError) as exc:
        raise LslUnavailable(
            f"LSL streaming needs pylsl: pip install 'assistlab[lsl]' (or pylsl>=1.16); import failed: {exc}"
        ) from exc
    return pylsl


class LslOutlets:
    """Outlets for force, position, commanded velocity and trial markers.

    Parameters
    ----------
    name : str
        Stream name prefix (``AssistLab`` → ``AssistLab-Force``, ...).
    source_id : str, optional
        Stable id of this rig, so recorders reconnect after a restart; defaults to
        ``assistlab-<hostname>``.
    rate_hz : float
        Nominal rate of the sample streams (the controller's 1/dt).
    """

    def __init__(self, name: str = "AssistLab", source_id: str | None = None, rate_hz: float = 1000.0):
        pylsl = import_pylsl()
        self._pylsl = pylsl
        self.name = name
        self.source_id = source_id or f"assistlab-{socket.gethostname()}"
        self.outlets: dict[str, Any] = {}
        for what, stype, unit in STREAMS:
            info = pylsl.StreamInfo(f"{name}-{what}", stype, 1, rate_hz, pylsl.cf_double64, f"{self.source_id}-{what}")
            ch = info.desc().append_child("channels").append_child("channel")
            ch.append_child_value("label", what.lower())
            ch.append_child_value("unit", unit)
            info.desc().append_child_value("manufacturer", "AssistLab")
            self.outlets[what] = pylsl.StreamOutlet(info, chunk_size=0, max_buffered=60)
        info = pylsl.StreamInfo(
            f"{name}-Markers", "Markers", 1, pylsl.IRREGULAR_RATE, pylsl.cf_string, f"{self.source_id}-Markers"
        )
        self.outlets["Markers"] = pylsl.StreamOutlet(info)
        # LSL's clock and perf_counter are both CLOCK_MONOTONIC on Linux; measure the
        # offset anyway (it is 0 there) so other platforms map correctly.
        self.offset_s = pylsl.local_clock() - time.perf_counter()

    def lsl_time(self, perf_ns: np.ndarray | int) -> np.ndarray | float:
        """perf_counter_ns readings → LSL time stamps, s.

        Parameters
        ----------
        perf_ns : int or numpy.ndarray
            `time.perf_counter_ns` readings.

        Returns
        -------
        float or numpy.ndarray
            LSL time, s.
        """
        return np.asarray(perf_ns, dtype=float) / 1e9 + self.offset_s

    def push(
        self, force: Sequence[float], position: Sequence[float], command: Sequence[float], read_ns: Sequence[int]
    ) -> None:
        """Push one chunk of samples (equal lengths), stamped with their read times.

        Parameters
        ----------
        force, position, command : sequence of float
            The chunk's f, x, vc.
        read_ns : sequence of int
            When each sample was read (`time.perf_counter_ns`).

        Returns
        -------
        None
        """
        n = len(force)
        if n == 0:
            return
        ts = self.lsl_time(np.asarray(read_ns)).tolist()
        for what, values in (("Force", force), ("Position", position), ("Command", command)):
            self.outlets[what].push_chunk(np.asarray(values, dtype=np.float64).reshape(n, 1), ts)

    def marker(self, text: str, info: Mapping[str, Any] | None = None, perf_ns: int | None = None) -> None:
        """Push a marker, e.g. ``trial_start`` with the trial's info as JSON.

        Parameters
        ----------
        text : str
            The marker.
        info : mapping, optional
            Appended as JSON.
        perf_ns : int, optional
            Its time (`time.perf_counter_ns`); default now.

        Returns
        -------
        None
        """
        if info:
            text = f"{text} {json.dumps(info, default=str, sort_keys=True)}"
        ts = 0.0 if perf_ns is None else float(self.lsl_time(perf_ns))
        self.outlets["Markers"].push_sample([text], ts)

    def have_consumers(self) -> bool:
        """True if any inlet is connected to any of the outlets.

        Returns
        -------
        bool
            Whether anyone listens.
        """
        return any(o.have_consumers() for o in self.outlets.values())

    def close(self) -> None:
        """Drop the outlets (recorders see the streams end).

        Returns
        -------
        None
        """
        self.outlets.clear()
