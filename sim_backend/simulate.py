"""Run one trial of the sampled model (docs/model.md) through the compiled kernel."""

from __future__ import annotations

import functools

import numpy as np

from . import kernel
from .params import AssistParams, ConstantMass, ExponentialMass, MassLaw, stability_report
from .results import Fault, SimResult, fault_from_code
from .sources import kernel_source_of

__all__ = ["simulate", "law_vector", "stability", "n_steps"]


def law_vector(law: MassLaw) -> np.ndarray:
    """Pack a mass law for the kernel.

    Parameters
    ----------
    law : ConstantMass or ExponentialMass
        The law.

    Returns
    -------
    numpy.ndarray
        ``law.vector()``.

    Raises
    ------
    TypeError
        For anything else.
    """
    if not isinstance(law, (ConstantMass, ExponentialMass)):
        raise TypeError(f"law must be ConstantMass or ExponentialMass, got {type(law).__name__}")
    return law.vector()


@functools.lru_cache(maxsize=1024)
def stability(params: AssistParams, law: MassLaw) -> tuple[bool, str]:
    """`stability_report`, cached (a batch asks it once per distinct pair).

    Parameters
    ----------
    params : AssistParams
        Rig parameters.
    law : ConstantMass or ExponentialMass
        Mass law.

    Returns
    -------
    tuple
        ``(ok, why)``.
    """
    return stability_report(params, law)


def n_steps(duration: float, dt: float) -> int:
    """Number of steps of a trial, ``round(duration / dt)``.

    Parameters
    ----------
    duration : float
        Trial length, s (>= 0).
    dt : float
        Sample period, s.

    Returns
    -------
    int
        Steps; the trial has one more sample.
    """
    if not duration >= 0:
        raise ValueError("duration must be >= 0")
    return int(round(duration / dt))


def simulate(params: AssistParams, law: MassLaw, source, duration: float = 5.0) -> SimResult:
    """Simulate one trial of the sampled power-assist model (docs/model.md).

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
    lv = law_vector(law)
    mode, fs, sp = kernel_source_of(source)
    n = n_steps(duration, params.dt)
    ok, why = stability(params, law)
    pv = params.vector()
    out = np.empty((9, (n if ok else 0) + 1), dtype=np.float64)
    m, code, step, t_on = kernel.run_trial(pv, lv, mode, fs, sp, n if ok else 0, out)
    if not ok:
        fault = Fault(reason=why, step=0, time=0.0)
    else:
        fault = fault_from_code(code, step, params.dt)
    if m < out.shape[1]:
        out = out[:, :m].copy()
    return SimResult(
        *out,
        fault=fault,
        t_on=None if np.isnan(t_on) else float(t_on),
        params=params,
        law=law,
    )
