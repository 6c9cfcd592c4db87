"""The 1 kHz real-time loop: the controller against a rig, on a monotonic clock.

`RealtimeLoop` runs one trial: each step it waits for its tick (sleeps until the last
`spin_us` of the wait, then spins on `time.perf_counter_ns`), reads the rig, computes
the command with `Controller`, writes it. It counts deadline misses and lateness, and
faults the trial — commanding zero velocity — after a run of consecutive misses, a lost
rig, a stroke or non-finite state, or an abort. It returns a `TrialRecording`, and
streams `SampleChunk`s to a callback while it runs.
"""

from __future__ import annotations

import gc
import math
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .controller import Controller
from .params import AssistParams, MassLaw, stability_report
from .results import Fault, SimResult
from .rig import Rig, RigError, RigLost, SampleTimeout

__all__ = [
    "SIGNALS",
    "SampleChunk",
    "TimingStats",
    "TrialRecording",
    "RealtimeLoop",
]

SIGNALS = ("t", "force", "xd", "vd", "x", "v", "vc", "m1", "a")

#: Causal velocity/acceleration estimate from the encoder (rigs that do not report
#: velocity): differences over this many samples (5 ms at 1 kHz: 0.2 mm/s resolution at
#: 1 µm a count, 2.5 ms lag). The stored recording replaces it with a centred
#: Savitzky–Golay derivative (no lag), see `_smooth_derivatives`.
_DIFF_SAMPLES = 5
_SAVGOL_WINDOW = 21
_SAVGOL_ORDER = 3


@dataclass
class SampleChunk:
    """Consecutive samples ``start .. start + len - 1`` of a running trial.

    ``signals`` maps each of `SIGNALS` to a float64 array (a copy). For a rig that does
    not report velocity, ``v`` and ``a`` here are causal estimates; the final recording
    holds the smoothed ones.

    Parameters
    ----------
    start : int
        Index of the first sample.
    signals : dict of str to numpy.ndarray
        One array per signal, equal lengths.
    """

    start: int
    signals: dict[str, np.ndarray]

    def __len__(self) -> int:
        return len(self.signals["t"])

    def to_json(self) -> dict[str, Any]:
        """``{"start": k0, "t": [...], "force": [...], ...}`` (NaN → None).

        Returns
        -------
        dict
            JSON-able lists.
        """
        out: dict[str, Any] = {"start": self.start}
        for name, arr in self.signals.items():
            out[name] = [None if not math.isfinite(v) else v for v in arr.tolist()]
        return out


def _json_safe(d: Mapping[str, Any]) -> dict[str, Any]:
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


def _pct_us(ns: np.ndarray) -> tuple[float, float, float]:
    if ns.size == 0:
        return (math.nan, math.nan, math.nan)
    us = ns.astype(float) / 1e3
    return (float(np.percentile(us, 50)), float(np.percentile(us, 99)), float(us.max()))


@dataclass
class TimingStats:
    """How well a trial kept its clock.

    ``lateness`` is how long after its tick a step began (paced only); ``step`` is the
    time from the start of a step to its command going out. A step misses its deadline
    when its sample did not arrive (`SampleTimeout`) or, paced, when its command went
    out after the next tick.

    Parameters
    ----------
    paced : bool
        Real time or as fast as possible.
    steps : int
        Samples recorded.
    misses, sample_timeouts, longest_miss_run : int
        Deadline misses, those from a missing sample, the longest run of them.
    lateness_us_p50, lateness_us_p99, lateness_us_max : float
        Step start − tick, µs (NaN unpaced).
    steps_late_over_1ms : int
        Steps that began more than 1 ms after their tick.
    step_us_p50, step_us_p99, step_us_max : float
        Step start → command out, µs.
    wall_s : float
        Wall time of the steps, s.
    realtime_priority : bool
        Whether the loop ran under SCHED_FIFO.
    """

    paced: bool
    steps: int
    misses: int
    sample_timeouts: int
    longest_miss_run: int
    lateness_us_p50: float
    lateness_us_p99: float
    lateness_us_max: float
    steps_late_over_1ms: int
    step_us_p50: float
    step_us_p99: float
    step_us_max: float
    wall_s: float
    realtime_priority: bool = False

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (JSON-able: NaN, e.g. lateness of an unpaced run, becomes None).

        Returns
        -------
        dict
            Field name to value.
        """
        return _json_safe(self.__dict__)


@dataclass
class TrialRecording:
    """One trial as run on a rig.

    Attributes
    ----------
    result : SimResult
        The samples, with the same arrays as `simulate` (``trial_metrics`` works on it)
        and ``result.fault`` (None, or why and when the loop stopped the trial).
    timing : TimingStats
    link : dict
        The rig's counters (for UDP: sent, received, dropped, late, duplicated,
        out_of_order, round-trip times, clamped commands).
    provenance : dict
        Rig facts and calibration (for the trial's record).
    read_ns : numpy.ndarray
        When each sample was read, `time.perf_counter_ns` (LSL's clock on Linux).

    Parameters
    ----------
    result, timing, link, provenance, read_ns
        As under Attributes.
    """

    result: SimResult
    timing: TimingStats
    link: dict[str, Any] = field(default_factory=dict)
    provenance: dict[str, Any] = field(default_factory=dict)
    read_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    @property
    def fault(self) -> Fault | None:
        """Why the trial stopped early, or None."""
        return self.result.fault

    def summary(self) -> dict[str, Any]:
        """JSON-able summary: fault, timing, link counters, provenance (no arrays).

        Returns
        -------
        dict
            ``{n_samples, fault, timing, link, provenance}``.
        """
        return {
            "n_samples": len(self.result),
            "fault": None if self.fault is None else self.fault.to_dict(),
            "timing": self.timing.to_dict(),
            "link": _json_safe(self.link),
            "provenance": dict(self.provenance),
        }


def _smooth_derivatives(x: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray] | None:
    if x.size < _SAVGOL_WINDOW:
        return None
    # scipy.signal takes seconds to import (numpy and the kernel alone about 1.5 s), and
    # only the recording of a rig without a velocity sensor needs it: a trial process
    # that drives the simulated rig never pays for it.
    from scipy.signal import savgol_filter  # noqa: PLC0415

    v = savgol_filter(x, _SAVGOL_WINDOW, _SAVGOL_ORDER, deriv=1, delta=dt, mode="interp")
    a = savgol_filter(x, _SAVGOL_WINDOW, _SAVGOL_ORDER, deriv=2, delta=dt, mode="interp")
    return v, a


def _try_realtime_priority(priority: int = 50) -> tuple[int, Any] | None:
    """Switch this thread to SCHED_FIFO; returns the policy to restore, or None."""
    try:
        before = (os.sched_getscheduler(0), os.sched_getparam(0))
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return before
    except (AttributeError, OSError):
        return None


def _restore_priority(before: tuple[int, Any] | None) -> None:
    if before is not None:
        try:
            os.sched_setscheduler(0, before[0], before[1])
        except OSError:
            pass


class RealtimeLoop:
    """Runs one trial of the controller against a rig.

    Parameters
    ----------
    rig : Rig
        Opened by the caller (`run_trial` does it); `run` calls ``start_trial`` and
        ``stop``.
    params : AssistParams
    law : ConstantMass or ExponentialMass
    duration : float
        Trial length, s: ``n = round(duration / dt)`` steps, samples k = 0..n.
    paced : bool
        True: one step per tick of dt (real time). False: as fast as possible.
    max_consecutive_misses : int
        This many deadline misses in a row fault the trial.
    spin_us : float
        Sleep until this long before a tick, then spin (the sleep's wake-up jitter is
        well below it on an idle Linux box).
    chunk_size : int
        Samples per `SampleChunk` passed to ``on_samples`` (the last may be shorter).
    on_samples : callable, optional
        ``on_samples(chunk)``, called in the loop's thread: keep it short, or run the
        loop in its own process (`run_trial(..., in_process=False)`).
    stop_event : object with ``is_set()``, optional
        Checked every step; when set the trial faults with reason "aborted".
    lsl : LslOutlets, optional
        Pushes force, position and command each chunk, and trial markers.
    realtime_priority : bool
        Try SCHED_FIFO for the loop (needs CAP_SYS_NICE; silently skipped otherwise).

    Raises
    ------
    ValueError
        If (params, law) lies outside the stable region: never drive it on a rig.
    """

    def __init__(
        self,
        rig: Rig,
        params: AssistParams,
        law: MassLaw,
        duration: float,
        *,
        paced: bool = True,
        max_consecutive_misses: int = 20,
        spin_us: float = 300.0,
        chunk_size: int = 50,
        on_samples: Callable[[SampleChunk], None] | None = None,
        stop_event: Any = None,
        lsl: Any = None,
        realtime_priority: bool = False,
    ):
        ok, why = stability_report(params, law)
        if not ok:
            raise ValueError(f"params: outside the stable region ({why})")
        if not duration >= 0:
            raise ValueError("duration: must be >= 0")
        if max_consecutive_misses < 1:
            raise ValueError("max_consecutive_misses: must be >= 1")
        if chunk_size < 1:
            raise ValueError("chunk_size: must be >= 1")
        if not 0 <= spin_us <= 0.8 * params.dt * 1e6:
            # spinning the whole period under SCHED_FIFO trips the kernel's RT
            # throttling (950 ms a second): the loop then stalls for 50 ms
            raise ValueError("spin_us: must be in 0 .. 0.8 * dt")
        self.rig = rig
        self.params = params
        self.law = law
        self.n = int(round(duration / params.dt))
        self.paced = bool(paced)
        self.max_consecutive_misses = int(max_consecutive_misses)
        self.spin_ns = int(spin_us * 1e3)
        self.chunk_size = int(chunk_size)
        self.on_samples = on_samples
        self.stop_event = stop_event
        self.lsl = lsl
        self.realtime_priority = realtime_priority
        self.controller = Controller(params, law)
        # first call of the compiled step loads/compiles it: not inside the trial
        self.controller.step(0, 0.0, 0.0)
        self.controller.reset()

    def run(self, trial_info: Mapping[str, Any] | None = None) -> TrialRecording:
        """Run the trial; always leaves the rig commanded to zero (``stop``).

        Parameters
        ----------
        trial_info : mapping, optional
            Passed to ``rig.start_trial`` and the LSL start marker.

        Returns
        -------
        TrialRecording
            The samples, fault, timing, link counters and provenance.
        """
        rig, p, ctrl, n = self.rig, self.params, self.controller, self.n
        dt, dt_ns = p.dt, int(round(p.dt * 1e9))
        tau, stroke = p.servo_tau, p.stroke
        sig = {name: np.empty(n + 1) for name in SIGNALS}
        t_, f_, xd_, vd_, x_, v_, vc_, m1_, a_ = (sig[s] for s in SIGNALS)
        read_ns = np.zeros(n + 1, dtype=np.int64)
        late_ns = np.zeros(n + 1, dtype=np.int64)
        step_ns = np.zeros(n + 1, dtype=np.int64)
        exact_v = callable(getattr(rig, "velocity", None))
        velocity = rig.velocity if exact_v else None
        W = _DIFF_SAMPLES
        pc = time.perf_counter_ns
        sleep = time.sleep
        spin_ns, paced = self.spin_ns, self.paced
        stop_event = self.stop_event
        chunk, on_samples, lsl = self.chunk_size, self.on_samples, self.lsl
        misses = timeouts = run = run_timeouts = longest = 0
        fault: Fault | None = None
        m = 0  # samples recorded
        sent = 0  # samples streamed
        rt_before = _try_realtime_priority() if self.realtime_priority else None
        rt = rt_before is not None
        gc_was = gc.isenabled()

        def flush(upto: int) -> None:
            nonlocal sent
            if upto <= sent:
                return
            if on_samples is not None:
                on_samples(SampleChunk(sent, {s: sig[s][sent:upto].copy() for s in SIGNALS}))
            if lsl is not None:
                lsl.push(f_[sent:upto], x_[sent:upto], vc_[sent:upto], read_ns[sent:upto])
            sent = upto

        ctrl.reset()
        info = dict(trial_info or {})
        try:
            rig.start_trial(info)
            if lsl is not None:
                lsl.marker("trial_start", info)
            gc.disable()
            f = x = 0.0
            t0 = pc() + 1_000_000
            wall0 = time.perf_counter()
            for k in range(n + 1):
                tick = t0 + k * dt_ns
                if paced:
                    wait = tick - pc()
                    if wait > spin_ns:
                        sleep((wait - spin_ns) / 1e9)
                    while pc() < tick:
                        pass
                begin = pc()
                late_ns[k] = begin - tick if paced else 0
                if stop_event is not None and stop_event.is_set():
                    fault = Fault("aborted", k, k * dt)
                    break
                missed = timed_out = False
                try:
                    f, x = rig.read()
                except SampleTimeout:
                    timeouts += 1
                    missed = timed_out = True  # hold the previous sample
                except RigLost as exc:
                    fault = Fault(str(exc) or "rig lost", k, k * dt)
                    break
                read_ns[k] = pc()
                if not (math.isfinite(f) and math.isfinite(x)):
                    fault = Fault("non-finite state", k, k * dt)
                    break
                if abs(x) > stroke:
                    fault = Fault("stroke exceeded", k, k * dt)
                    break
                if exact_v:
                    v = velocity()
                elif k >= W:
                    v = (x - x_[k - W]) / (W * dt)
                elif k > 0:
                    v = (x - x_[0]) / (k * dt)
                else:
                    v = 0.0
                xd_[k] = ctrl.xd
                vd_[k] = ctrl.vd
                vc = ctrl.step(k, f, x)
                t_[k] = k * dt
                f_[k] = f
                x_[k] = x
                v_[k] = v
                vc_[k] = vc
                m1_[k] = ctrl.m1
                if exact_v:
                    a_[k] = (vc - v) / tau
                elif k >= W:
                    a_[k] = (v - v_[k - W]) / (W * dt)
                else:
                    a_[k] = 0.0
                m = k + 1
                if k < n:
                    if not (math.isfinite(ctrl.xd) and math.isfinite(ctrl.vd)):
                        fault = Fault("non-finite state", k + 1, (k + 1) * dt)
                        break
                    try:
                        rig.write(vc)
                    except RigLost as exc:
                        fault = Fault(str(exc) or "rig lost", k + 1, (k + 1) * dt)
                        break
                    except OSError as exc:
                        fault = Fault(f"rig lost: {exc}", k + 1, (k + 1) * dt)
                        break
                end = pc()
                step_ns[k] = end - begin
                if paced and end > tick + dt_ns:
                    missed = True
                if missed:
                    misses += 1
                    run += 1
                    run_timeouts += timed_out
                    longest = max(longest, run)
                    if run >= self.max_consecutive_misses:
                        why = " (no sample from the rig)" if run_timeouts == run else ""
                        fault = Fault(f"{run} consecutive deadline misses{why}", k + 1, (k + 1) * dt)
                        break
                else:
                    run = run_timeouts = 0
                if m - sent >= chunk:
                    flush(m)
            wall = time.perf_counter() - wall0
        finally:
            if gc_was:
                gc.enable()
            _restore_priority(rt_before)
            try:
                rig.stop()
            except (RigError, OSError):
                pass
        flush(m)
        if lsl is not None:
            lsl.marker(
                "fault" if fault else "trial_end",
                {"reason": fault.reason, "step": fault.step} if fault else {"samples": m},
            )
        return self._record(sig, m, fault, exact_v, read_ns, late_ns, step_ns, misses, timeouts, longest, wall, rt)

    def _record(
        self, sig, m, fault, exact_v, read_ns, late_ns, step_ns, misses, timeouts, longest, wall, rt
    ) -> TrialRecording:
        arrays = {s: sig[s][: max(m, 1)].copy() for s in SIGNALS}
        if m == 0:  # faulted before the first sample: one sample at rest
            for s in SIGNALS:
                arrays[s][:] = 0.0
            arrays["force"][:] = math.nan
            arrays["m1"][:] = self.controller.m1
        prov = {}
        prov_fn = getattr(self.rig, "provenance", None)
        if callable(prov_fn):
            prov = dict(prov_fn())
        if not exact_v:
            smooth = _smooth_derivatives(arrays["x"], self.params.dt) if m > 0 else None
            if smooth is not None:
                arrays["v"], arrays["a"] = smooth
            prov["velocity_estimate"] = (
                f"savgol(window={_SAVGOL_WINDOW}, order={_SAVGOL_ORDER}) of the encoder position"
            )
        result = SimResult(**arrays, fault=fault, t_on=self.controller.t_on, params=self.params, law=self.law)
        stats_fn = getattr(self.rig, "stats", None)
        link = dict(stats_fn()) if callable(stats_fn) else {}
        la = late_ns[:m] if self.paced else np.zeros(0, dtype=np.int64)
        lp = _pct_us(la)
        sp = _pct_us(step_ns[:m])
        timing = TimingStats(
            paced=self.paced,
            steps=m,
            misses=misses,
            sample_timeouts=timeouts,
            longest_miss_run=longest,
            lateness_us_p50=lp[0],
            lateness_us_p99=lp[1],
            lateness_us_max=lp[2],
            steps_late_over_1ms=int(np.count_nonzero(la > 1_000_000)),
            step_us_p50=sp[0],
            step_us_p99=sp[1],
            step_us_max=sp[2],
            wall_s=wall,
            realtime_priority=rt,
        )
        return TrialRecording(result=result, timing=timing, link=link, provenance=prov, read_ns=read_ns[:m].copy())
