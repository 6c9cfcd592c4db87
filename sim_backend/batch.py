"""Run many trials in one compiled call, metrics only (or signals on request)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from . import kernel
from .params import AssistParams, ConstantMass, ExponentialMass, MassLaw
from .results import BATCH_DTYPE, BatchResult, Fault, SimResult, fault_from_code
from .simulate import law_vector, n_steps, stability
from .sources import kernel_source_of

__all__ = ["simulate_batch"]

_EMPTY_FS = np.zeros(0, dtype=np.float64)


def _broadcast(name: str, value, kinds: tuple[type, ...]) -> list | None:
    if isinstance(value, kinds):
        return None
    if isinstance(value, (list, tuple)):
        return list(value)
    raise TypeError(f"{name} must be one value or a list of them")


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
    S = np.zeros((ntr, len(kernel.SUBJECT_FIELDS)))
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
            lv = lv_cache[id(law)] = law_vector(law)
        parts = sp_cache.get(id(src))
        if parts is None:
            parts = sp_cache[id(src)] = kernel_source_of(src)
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
        n = n_steps(float(d_list[i]), p.dt)
        ok, why = stability(p, law)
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

    rows = np.empty(ntr, dtype=BATCH_DTYPE)
    for j, name in enumerate(kernel.METRIC_FIELDS):
        rows[name] = out_m[:, j]
    faults: list[Fault | None] = []
    for i in range(ntr):
        if i in unstable:
            out_code[i], out_step[i] = kernel.FAULT_UNSTABLE, 0
            faults.append(Fault(reason=unstable[i], step=0, time=0.0))
        else:
            faults.append(fault_from_code(int(out_code[i]), int(out_step[i]), p_list[i].dt))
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
