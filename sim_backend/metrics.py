"""Per-trial metrics: peak load force, velocity, acceleration, displacement and their times."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .kernel import METRIC_FIELDS, N_METRICS, trial_metrics_kernel
from .results import SimResult

__all__ = ["TrialMetrics", "trial_metrics"]


@dataclass(frozen=True)
class TrialMetrics:
    """Metrics of one trial (docs/model.md: PLF = max |f|, peak velocity = max |v|, ...).

    Parameters
    ----------
    peak_load_force : float
        max |f|, N.
    time_peak_load_force : float
        Time of the first sample at the PLF, s.
    peak_velocity : float
        max |v|, m/s.
    time_peak_velocity : float
        Its time, s.
    peak_acceleration : float
        max |a|, m/s^2.
    time_peak_acceleration : float
        Its time, s.
    peak_displacement : float
        max |x|, m.
    time_peak_displacement : float
        Its time, s.
    lag_plf_to_peak_displacement : float
        ``time_peak_displacement - time_peak_load_force``, s.
    final_displacement : float
        x at the last sample, m.
    movement_onset : float
        First time with ``|v|`` above 5 % of the peak velocity (NaN if no motion), s.
    duration : float
        Time span of the samples, s.
    n_samples : int
        Number of samples.
    faulted : bool
        Whether the run stopped early.
    fault_reason : str or None
        The fault's reason.
    """

    peak_load_force: float
    time_peak_load_force: float
    peak_velocity: float
    time_peak_velocity: float
    peak_acceleration: float
    time_peak_acceleration: float
    peak_displacement: float
    time_peak_displacement: float
    lag_plf_to_peak_displacement: float
    final_displacement: float
    movement_onset: float
    duration: float
    n_samples: int
    faulted: bool = False
    fault_reason: str | None = None

    def as_dict(self) -> dict:
        """Return the metrics as a JSON-friendly dict.

        Returns
        -------
        dict
            Field name to value.
        """
        return asdict(self)


def trial_metrics(res: SimResult) -> TrialMetrics:
    """Compute the metrics of one trial (simulated or recorded).

    Uses the same compiled function as :func:`sim_backend.simulate_batch`, so both give
    identical numbers.

    Parameters
    ----------
    res : SimResult
        The trial's samples (``t``, ``force``, ``x``, ``v``, ``a`` are used).

    Returns
    -------
    TrialMetrics
        The metrics.
    """
    out = np.empty(N_METRICS)
    c = np.ascontiguousarray
    trial_metrics_kernel(c(res.t), c(res.force), c(res.x), c(res.v), c(res.a), len(res.t), out)
    values = dict(zip(METRIC_FIELDS, out.tolist()))
    values["n_samples"] = int(values["n_samples"])
    return TrialMetrics(
        **values,
        faulted=res.fault is not None,
        fault_reason=None if res.fault is None else res.fault.reason,
    )
