"""Run trials of the sampled model: force sources, results, faults, single and batch runs."""

from __future__ import annotations

import functools
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import kernel
from .params import AssistParams, ConstantMass, ExponentialMass, MassLaw, stability_report

__all__ = [
    "ForceTrace",
    "Fault",
    "SimResult",
    "BatchResult",
    "simulate",
    "simulate_batch",
]

_N_SUBJECT = len(kernel.SUBJECT_FIELDS)
_EMPTY_SP = np.zeros(_N_SUBJECT, dtype=np.float64)
_EMPTY_FS = np.zeros(0, dtype=np.float64)
_FAULT_REASONS = {
    kernel.FAULT_NONFINITE: "non-finite state",
    kernel.FAULT_STROKE: "stroke exceeded",
}


class ForceTrace:
    """A recorded or synthetic load-force trace, open loop.

    Step k uses ``samples[k]``; past the end the force is 0.

    Parameters
    ----------
    samples : array_like
        Force samples at ``t_k = k * dt``, N.

    Raises
    ------
    ValueError
        If ``samples`` is not one-dimensional or holds non-finite values.
    """

    def __init__(self, samples: Iterable[float]):
        arr = np.ascontiguousarray(np.asarray(samples, dtype=np.float64))
        if arr.ndim != 1:
            raise ValueError("samples must be one-dimensional")
        if not np.all(np.isfinite(arr)):
            raise ValueError("samples must be finite")
        self.samples = arr
        self.samples.setflags(write=False)

    def __len__(self) -> int:
        return self.samples.shape[0]

    def __repr__(self) -> str:
        return f"ForceTrace(<{len(self)} samples>)"

    def kernel_source(self) -> tuple[int, np.ndarray, np.ndarray]:
        """Pack the source for the compiled kernel.

        Returns
        -------
        tuple
            ``(mode=0, samples, unused subject vector)``.
        """
        return 0, self.samples, _EMPTY_SP


@dataclass(frozen=True)
class Fault:
    """Why and when a run stopped early.

    Parameters
    ----------
    reason : str
        ``"non-finite state"``, ``"stroke exceeded"`` or ``"unstable ..."``
        (parameters outside the stable region, detected before the first step).
    step : int
        First sample index whose state was invalid (0 for an unstable configuration).
    time : float
        ``step * dt``, s.
    """

    reason: str
    step: int
    time: float

    def to_dict(self) -> dict[str, Any]:
        """Return the fault as a JSON-friendly dict.

        Returns
        -------
        dict
            ``{"reason", "step", "time"}``.
        """
        return {"reason": self.reason, "step": int(self.step), "time": float(self.time)}


_ARRAY_FIELDS = ("t", "force", "xd", "vd", "x", "v", "vc", "m1", "a")


@dataclass
class SimResult:
    """Sampled signals of one trial (all float64 arrays of equal length).

    Parameters
    ----------
    t : numpy.ndarray
        Sample times ``t_k = k * dt``, s.
    force : numpy.ndarray
        Load force f_k, N.
    xd, vd : numpy.ndarray
        Controller (desired) position (m) and velocity (m/s).
    x, v : numpy.ndarray
        Slider position (m) and velocity (m/s).
    vc : numpy.ndarray
        Commanded velocity (Eq. 6), m/s.
    m1 : numpy.ndarray
        Inertial mass m1(t_k), kg.
    a : numpy.ndarray
        Slider acceleration ``(vc - v) / servo_tau``, m/s^2.
    fault : Fault or None, default None
        Why the run stopped early, or None.
    t_on : float or None, default None
        Trigger time of the exponential law, s.
    params : AssistParams or None, default None
        Parameters of the run (None for a recording built elsewhere).
    law : ConstantMass or ExponentialMass or None, default None
        Mass law of the run.
    """

    t: np.ndarray
    force: np.ndarray
    xd: np.ndarray
    vd: np.ndarray
    x: np.ndarray
    v: np.ndarray
    vc: np.ndarray
    m1: np.ndarray
    a: np.ndarray
    fault: Fault | None = None
    t_on: float | None = None
    params: AssistParams | None = field(default=None, repr=False)
    law: MassLaw | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        lengths = set()
        for name in _ARRAY_FIELDS:
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            if arr.ndim != 1:
                raise ValueError(f"{name} must be one-dimensional")
            object.__setattr__(self, name, arr)
            lengths.add(arr.shape[0])
        if len(lengths) != 1:
            raise ValueError("all signals must have the same length")
        if self.t.shape[0] == 0:
            raise ValueError("a result needs at least one sample")

    @classmethod
    def from_samples(
        cls,
        *,
        force: Sequence[float],
        x: Sequence[float],
        v: Sequence[float],
        a: Sequence[float],
        t: Sequence[float] | None = None,
        dt: float | None = None,
        xd: Sequence[float] | None = None,
        vd: Sequence[float] | None = None,
        vc: Sequence[float] | None = None,
        m1: Sequence[float] | None = None,
        fault: Fault | None = None,
        t_on: float | None = None,
        params: AssistParams | None = None,
        law: MassLaw | None = None,
    ) -> SimResult:
        """Build a result from per-step samples gathered elsewhere (e.g. a rig recording).

        Parameters
        ----------
        force, x, v, a : sequence of float
            Load force, slider position, velocity, acceleration per sample.
        t : sequence of float, optional
            Sample times; default ``k * dt``.
        dt : float, optional
            Sample period used when ``t`` is missing (default ``params.dt`` or 1e-3).
        xd, vd, vc, m1 : sequence of float, optional
            Controller signals; missing ones are filled with NaN.
        fault, t_on, params, law
            As in the class.

        Returns
        -------
        SimResult
            The result; :func:`sim_backend.trial_metrics` works on it.
        """
        n = len(force)
        if t is None:
            step = dt if dt is not None else (params.dt if params is not None else 1e-3)
            t = np.arange(n, dtype=np.float64) * step
        nan = np.full(n, np.nan)
        return cls(
            t=t,
            force=force,
            xd=nan if xd is None else xd,
            vd=nan if vd is None else vd,
            x=x,
            v=v,
            vc=nan if vc is None else vc,
            m1=nan if m1 is None else m1,
            a=a,
            fault=fault,
            t_on=t_on,
            params=params,
            law=law,
        )

    def __len__(self) -> int:
        return self.t.shape[0]

    def as_dict(self) -> dict[str, np.ndarray]:
        """Return the signals by name.

        Returns
        -------
        dict
            ``{"t": ..., "force": ..., ..., "a": ...}``.
        """
        return {name: getattr(self, name) for name in _ARRAY_FIELDS}

    def to_csv(self, path) -> None:
        """Write the signals as CSV with a header ``t,force,xd,vd,x,v,vc,m1,a``.

        Parameters
        ----------
        path : str or path-like
            Output file.

        Returns
        -------
        None
        """
        data = np.column_stack([getattr(self, name) for name in _ARRAY_FIELDS])
        np.savetxt(path, data, delimiter=",", header=",".join(_ARRAY_FIELDS), comments="", fmt="%.17g")


def _law_vector(law: MassLaw) -> np.ndarray:
    if not isinstance(law, (ConstantMass, ExponentialMass)):
        raise TypeError(f"law must be ConstantMass or ExponentialMass, got {type(law).__name__}")
    return law.vector()


def _source_parts(source) -> tuple[int, np.ndarray, np.ndarray]:
    if isinstance(source, (list, tuple, np.ndarray)):
        source = ForceTrace(source)
    try:
        return source.kernel_source()
    except AttributeError:
        raise TypeError(f"source must be a ForceTrace or a VirtualSubject, got {type(source).__name__}") from None


@functools.lru_cache(maxsize=1024)
def _stability(params: AssistParams, law: MassLaw) -> tuple[bool, str]:
    return stability_report(params, law)


def _n_steps(duration: float, dt: float) -> int:
    if not duration >= 0:
        raise ValueError("duration must be >= 0")
    return int(round(duration / dt))


def _make_fault(code: int, step: int, dt: float, reason: str | None = None) -> Fault | None:
    if code == kernel.FAULT_NONE:
        return None
    return Fault(reason=reason or _FAULT_REASONS[code], step=int(step), time=float(step * dt))


def simulate(params: AssistParams, law: MassLaw, source, duration: float = 5.0) -> SimResult:
    """Simulate one trial of the sampled power-assist model (DOMAIN.md, "The model").

    Parameters
    ----------
    params : AssistParams
        Rig parameters.
    law : ConstantMass or ExponentialMass
        Mass law for m1.
    source : ForceTrace, VirtualSubject or array_like
        Load force: a trace (open loop; an array is wrapped in a ForceTrace) or a
        virtual subject (closed loop, its force computed in the compiled loop from the
        slider's sampled position and velocity).
    duration : float, default 5.0
        Trial length, s; ``n = round(duration / dt)`` steps, ``n + 1`` samples.

    Returns
    -------
    SimResult
        Samples ``k = 0..n`` (fewer if the run faulted; then ``fault`` says why and
        when). Outside the stable region (:func:`sim_backend.params.stability_report`)
        the run faults at step 0 with only sample 0. Never raises for a fault.

    Raises
    ------
    ValueError, TypeError
        For invalid arguments (not for numerical faults).

    Examples
    --------
    >>> res = simulate(AssistParams(), ConstantMass(0.5), ForceTrace([1.0] * 100), 0.5)
    >>> len(res.t)
    501
    """
    if not isinstance(params, AssistParams):
        raise TypeError("params must be an AssistParams")
    lv = _law_vector(law)
    mode, fs, sp = _source_parts(source)
    n = _n_steps(duration, params.dt)
    ok, why = _stability(params, law)
    pv = params.vector()
    out = np.empty((9, (n if ok else 0) + 1), dtype=np.float64)
    m, code, step, t_on = kernel.run_trial(pv, lv, mode, fs, sp, n if ok else 0, out)
    if not ok:
        fault = Fault(reason=why, step=0, time=0.0)
    else:
        fault = _make_fault(code, step, params.dt)
    if m < out.shape[1]:
        out = out[:, :m].copy()
    return SimResult(
        *out,
        fault=fault,
        t_on=None if np.isnan(t_on) else float(t_on),
        params=params,
        law=law,
    )


def _broadcast(name: str, value, kinds: tuple[type, ...]) -> list | None:
    if isinstance(value, kinds):
        return None
    if isinstance(value, (list, tuple)):
        return list(value)
    raise TypeError(f"{name} must be one value or a list of them")


@dataclass
class BatchResult:
    """Results of :func:`simulate_batch`, one row per trial.

    Parameters
    ----------
    metrics : numpy.ndarray
        Structured array with the fields of :class:`sim_backend.TrialMetrics` plus
        ``fault_code`` (0 none, 1 non-finite, 2 stroke, 3 unstable), ``fault_step``
        (-1 if none), ``fault_time`` (NaN if none) and ``t_on`` (NaN if never).
    faults : list of Fault or None
        Per-trial fault.
    signals : list of SimResult or None
        Per-trial signals, only with ``return_signals=True``.
    """

    metrics: np.ndarray
    faults: list
    signals: list | None = None

    def __len__(self) -> int:
        return self.metrics.shape[0]

    def as_dict(self) -> dict[str, np.ndarray]:
        """Return the metrics as a dict of column arrays.

        Returns
        -------
        dict
            Field name to a 1-D array (one value per trial).
        """
        return {name: self.metrics[name] for name in self.metrics.dtype.names}

    @property
    def faulted(self) -> np.ndarray:
        """Boolean mask of faulted trials."""
        return self.metrics["fault_code"] != 0


_BATCH_DTYPE = np.dtype(
    [(name, np.int64 if name == "n_samples" else np.float64) for name in kernel.METRIC_FIELDS]
    + [("fault_code", np.int8), ("fault_step", np.int64), ("fault_time", np.float64), ("t_on", np.float64)]
)


def simulate_batch(
    params: AssistParams | Sequence[AssistParams],
    laws: MassLaw | Sequence[MassLaw],
    sources,
    duration: float | Sequence[float] = 5.0,
    return_signals: bool = False,
    parallel: bool = True,
) -> BatchResult:
    """Simulate many trials in one compiled call.

    Any of ``params``, ``laws``, ``sources`` and ``duration`` may be one value (used
    for every trial) or a list (one per trial); lists must have equal lengths.

    Parameters
    ----------
    params : AssistParams or sequence of AssistParams
        Rig parameters.
    laws : ConstantMass, ExponentialMass or a sequence of them
        Mass laws.
    sources : ForceTrace, VirtualSubject or a sequence of them
        Force sources.
    duration : float or sequence of float, default 5.0
        Trial lengths, s.
    return_signals : bool, default False
        Also return every trial's :class:`SimResult` (memory grows with the batch).
    parallel : bool, default True
        Use numba threads (metrics only): all of ``numba.get_num_threads()`` (all cores
        unless ``NUMBA_NUM_THREADS`` / ``numba.set_num_threads`` limit them); False runs
        on one thread. Both give identical metrics.

    Returns
    -------
    BatchResult
        Metrics one row per trial (faulted trials flagged per row), and the signals
        if asked for.

    Raises
    ------
    ValueError
        If list lengths disagree.
    """
    from .subjects import VirtualSubject  # noqa: F401  (sources may be subjects)

    lists = {
        "params": _broadcast("params", params, (AssistParams,)),
        "laws": _broadcast("laws", laws, (ConstantMass, ExponentialMass)),
        "sources": None if not isinstance(sources, (list, tuple)) else list(sources),
        "duration": None if np.isscalar(duration) else list(duration),
    }
    sizes = {len(v) for v in lists.values() if v is not None}
    if len(sizes) > 1:
        raise ValueError(f"list arguments must have equal lengths, got {sorted(sizes)}")
    ntr = sizes.pop() if sizes else 1
    p_list = lists["params"] or [params] * ntr
    l_list = lists["laws"] or [laws] * ntr
    s_list = lists["sources"] or [sources] * ntr
    d_list = lists["duration"] or [duration] * ntr

    P = np.empty((ntr, 11))
    L = np.empty((ntr, 6))
    S = np.zeros((ntr, _N_SUBJECT))
    modes = np.zeros(ntr, dtype=np.int64)
    ns = np.empty(ntr, dtype=np.int64)
    fs_off = np.zeros(ntr, dtype=np.int64)
    fs_len = np.zeros(ntr, dtype=np.int64)
    traces: list[np.ndarray] = []
    unstable: dict[int, str] = {}
    pv_cache: dict[int, np.ndarray] = {}
    lv_cache: dict[int, np.ndarray] = {}
    sp_cache: dict[int, tuple] = {}
    trace_pos: dict[int, tuple[int, int]] = {}
    total = 0
    for i in range(ntr):
        p, law, src = p_list[i], l_list[i], s_list[i]
        if not isinstance(p, AssistParams):
            raise TypeError("params must be AssistParams")
        pv = pv_cache.get(id(p))
        if pv is None:
            pv = pv_cache[id(p)] = p.vector()
        lv = lv_cache.get(id(law))
        if lv is None:
            lv = lv_cache[id(law)] = _law_vector(law)
        parts = sp_cache.get(id(src))
        if parts is None:
            parts = sp_cache[id(src)] = _source_parts(src)
        P[i] = pv
        L[i] = lv
        mode, fs, sp = parts
        modes[i] = mode
        S[i] = sp
        if mode == 0 and fs.shape[0]:
            key = id(fs)
            if key not in trace_pos:
                trace_pos[key] = (total, fs.shape[0])
                traces.append(fs)
                total += fs.shape[0]
            fs_off[i], fs_len[i] = trace_pos[key]
        n = _n_steps(float(d_list[i]), p.dt)
        ok, why = _stability(p, law)
        if not ok:
            unstable[i] = why
            n = 0
        ns[i] = n
    fs_flat = np.concatenate(traces) if traces else _EMPTY_FS

    out_m = np.empty((ntr, kernel.N_METRICS))
    out_code = np.empty(ntr, dtype=np.int64)
    out_step = np.empty(ntr, dtype=np.int64)
    out_ton = np.empty(ntr)
    signals = None
    if return_signals:
        signals = []
        for i in range(ntr):
            out = np.empty((9, ns[i] + 1))
            fs = fs_flat[fs_off[i] : fs_off[i] + fs_len[i]]
            m, code, step, ton = kernel.run_trial(P[i], L[i], modes[i], fs, S[i], ns[i], out)
            kernel.trial_metrics_kernel(out[0], out[1], out[4], out[5], out[8], m, out_m[i])
            out_code[i], out_step[i], out_ton[i] = code, step, ton
            signals.append(out[:, :m] if m < out.shape[1] else out)
    elif parallel:
        kernel.run_batch_parallel(P, L, modes, fs_flat, fs_off, fs_len, S, ns, out_m, out_code, out_step, out_ton)
    else:
        kernel.run_batch(P, L, modes, fs_flat, fs_off, fs_len, S, ns, out_m, out_code, out_step, out_ton)

    rows = np.empty(ntr, dtype=_BATCH_DTYPE)
    for j, name in enumerate(kernel.METRIC_FIELDS):
        rows[name] = out_m[:, j]
    faults: list[Fault | None] = []
    for i in range(ntr):
        if i in unstable:
            out_code[i], out_step[i] = kernel.FAULT_UNSTABLE, 0
            faults.append(Fault(reason=unstable[i], step=0, time=0.0))
        else:
            faults.append(_make_fault(int(out_code[i]), int(out_step[i]), p_list[i].dt))
    rows["fault_code"] = out_code
    rows["fault_step"] = out_step
    rows["fault_time"] = np.where(out_step >= 0, out_step * P[:, 0], np.nan)
    rows["t_on"] = out_ton
    results = None
    if signals is not None:
        results = []
        for i, sig in enumerate(signals):
            ton = float(out_ton[i])
            results.append(
                SimResult(*sig, fault=faults[i], t_on=None if np.isnan(ton) else ton, params=p_list[i], law=l_list[i])
            )
    return BatchResult(metrics=rows, faults=faults, signals=results)
