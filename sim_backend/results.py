"""Result objects of a run: one trial's signals (`SimResult`), a batch's metrics (`BatchResult`), faults."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import kernel
from .params import AssistParams, MassLaw

__all__ = ["Fault", "SimResult", "BatchResult", "BATCH_DTYPE", "fault_from_code"]

_FAULT_REASONS = {
    kernel.FAULT_NONFINITE: "non-finite state",
    kernel.FAULT_STROKE: "stroke exceeded",
}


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


def fault_from_code(code: int, step: int, dt: float) -> Fault | None:
    """The `Fault` a kernel's fault code stands for.

    Parameters
    ----------
    code : int
        ``kernel.FAULT_*`` code (0: none).
    step : int
        First invalid sample index.
    dt : float
        Sample period, s.

    Returns
    -------
    Fault or None
        None for ``FAULT_NONE``.
    """
    if code == kernel.FAULT_NONE:
        return None
    return Fault(reason=_FAULT_REASONS[code], step=int(step), time=float(step * dt))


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


BATCH_DTYPE = np.dtype(
    [(name, np.int64 if name == "n_samples" else np.float64) for name in kernel.METRIC_FIELDS]
    + [("fault_code", np.int8), ("fault_step", np.int64), ("fault_time", np.float64), ("t_on", np.float64)]
)
