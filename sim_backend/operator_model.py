"""The virtual operator's motor model, compiled: the hand's force on the box, sample by sample.

The model (docs/sim_backend.md, "The virtual operator", gives its sources):

* **Plan**: a minimum-jerk equilibrium trajectory (Flash & Hogan 1985) of distance D,
  x_p = D·φ(s), whose phase s advances from the onset at the rate ω = pace / T.
* **Vigor from the felt inertia**: the operator feels the inertia m1 from the first
  sample in contact, as a percept p that follows m1 with a lag (time constant
  ``percept_tau``). Up to the inertia it expects (``expected_inertia``) it moves at its
  own pace; above it, slower: pace = (expected_inertia / p) ** vigor_exponent.
* **Force**: the inverse model of the felt object (p·a_p, plus the resistance it
  expects, ramped in with the planned velocity) and the hand's impedance around the
  plan: f = p·a_p + r_ff·min(1, v_p / v_ff) + K (x_p − x) + B (v_p − v).
* **Hold and release**: once the reach is done (s = 1) the hand holds the box for
  ``hold`` seconds, then its force fades to zero over ``release_ramp`` (raised cosine).

One trial's operator state is ``(s, p, t_release)``: the phase, the percept (negative
before the first contact sample) and the release time (infinite until the reach is
done). Every code path (the kernel's closed loop, its batch, and the Python-side
`operator_step` of a simulated rig) runs `_operator_force` on scalars, so all give the
same numbers.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["OPERATOR_FIELDS", "OPERATOR_STATE", "operator_step", "operator_alpha"]

#: Packed operator parameters (``VirtualSubject.vector()``), in this order.
OPERATOR_FIELDS = (
    "onset",  # s, start of the reach
    "inv_reach_duration",  # 1/s, 1 / T: the phase rate at the operator's own pace
    "reach_distance",  # m, D
    "stiffness",  # N/m, K
    "damping",  # N s/m, B
    "hold",  # s, from the end of the reach to the release
    "release_ramp",  # s, the force fades to 0 over this time
    "expected_inertia",  # kg, the inertia the operator expects
    "vigor_exponent",  # pace = (expected_inertia / p) ** vigor_exponent above it
    "percept_tau",  # s, lag of the felt inertia behind m1
    "resistance_feedforward",  # N, r_ff
    "inv_feedforward_speed",  # s/m, 1 / v_ff
)
#: Per-trial operator state, in this order (`operator_step`'s ``state``).
OPERATOR_STATE = ("phase", "percept", "release_time", "percept_alpha")

_INF = math.inf


def _kernel(**options):
    # as sim_backend.kernel: cached, numpy's error model (no zero-divisor branches)
    return njit(cache=True, error_model="numpy", **options)


@_kernel(inline="always")
def _alpha(tau, dt):
    # per-sample weight of the percept's first-order lag, exact for a held m1
    return -math.expm1(-dt / tau)


@_kernel(inline="always")
def _operator_force(t, dt, x, v, m1_prev, s, p, trel, alpha, onset, iT, D, K, B, hold, ramp, mexp, gam, rff, ivff):
    # The hand's force f_k at sample time t from the slider's x_k, v_k and the inertia
    # m1 of the previous sample (the percept's input), and the operator state after
    # the sample: (f, s, p, trel). Scalars only (inlined in the kernel's loops).
    if t >= onset:
        # the percept starts at the first inertia felt, then lags m1
        p = m1_prev if p < 0.0 else p + alpha * (m1_prev - p)
    pace = 1.0
    if p > mexp:
        pace = (mexp / p) ** gam
    om = pace * iT
    # min-jerk shape at the phase s in [0, 1] (s = 0 until the onset): exactly 0 at
    # s = 0 and (D, 0, 0) at s = 1, so no branch is needed before or after the reach
    s2 = s * s
    xp = D * s2 * s * (10.0 - 15.0 * s + 6.0 * s2)
    vp = D * om * s2 * (30.0 - 60.0 * s + 30.0 * s2)
    ap = D * om * om * s * (60.0 - 180.0 * s + 120.0 * s2)
    ff = vp * ivff
    if ff > 1.0:
        ff = 1.0
    mf = p if p > 0.0 else 0.0
    f = mf * ap + rff * ff + K * (xp - x) + B * (vp - v)
    if t >= trel:
        if t < trel + ramp:
            f *= 0.5 * (1.0 + math.cos(math.pi * (t - trel) / ramp))
        else:
            f = 0.0
    if t >= onset and s < 1.0:
        s += om * dt
        if s >= 1.0:
            s = 1.0
            trel = t + hold
    return f, s, p, trel


@_kernel(inline="always")
def _quiet_after(trel, ramp):
    # time from which the operator's force is exactly 0 for good (inf until known)
    return trel + ramp


@_kernel()
def operator_alpha(tau, dt):
    """Per-sample weight of the percept's lag, ``1 - exp(-dt / tau)``.

    Parameters
    ----------
    tau : float
        ``percept_tau``, s.
    dt : float
        Sample period, s.

    Returns
    -------
    float
        The weight (the same number every code path uses).
    """
    return _alpha(tau, dt)


@_kernel()
def operator_step(sp, state, t, dt, x, v, m1_prev):
    """One sample of the operator (the Python-side path of a simulated rig).

    Parameters
    ----------
    sp : numpy.ndarray
        Packed parameters, ``OPERATOR_FIELDS``.
    state : numpy.ndarray
        ``OPERATOR_STATE``, updated in place (start: ``[0, -1, inf, operator_alpha(tau, dt)]``).
    t, dt : float
        Sample time and period, s.
    x, v : float
        Slider position (m) and velocity (m/s) at the sample.
    m1_prev : float
        Inertia m1 of the previous sample, kg (the percept's input).

    Returns
    -------
    float
        Load force f_k, N.
    """
    f, s, p, trel = _operator_force(
        t,
        dt,
        x,
        v,
        m1_prev,
        state[0],
        state[1],
        state[2],
        state[3],
        sp[0],
        sp[1],
        sp[2],
        sp[3],
        sp[4],
        sp[5],
        sp[6],
        sp[7],
        sp[8],
        sp[10],
        sp[11],
    )
    state[0] = s
    state[1] = p
    state[2] = trel
    return f


def initial_state(sp: np.ndarray, dt: float) -> np.ndarray:
    """A fresh operator state for one trial.

    Parameters
    ----------
    sp : numpy.ndarray
        Packed parameters, ``OPERATOR_FIELDS``.
    dt : float
        Sample period, s.

    Returns
    -------
    numpy.ndarray
        ``[phase 0, percept -1 (no contact yet), release time inf, percept weight]``.
    """
    return np.array([0.0, -1.0, _INF, operator_alpha(float(sp[9]), float(dt))])
