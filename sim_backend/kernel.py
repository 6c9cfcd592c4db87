"""Compiled (numba) step loop of the sampled power-assist model: the only code path of a run.

Packed inputs (built by :mod:`sim_backend.simulate`):

* ``pv`` rig parameters ``[dt, gain, servo_tau, mu, m2, g, v_eps, stroke,
  1/servo_tau, 1/v_eps, mu*m2*g]``
* ``lv`` mass law ``[kind, p0, p1, p2, threshold, 1/m1]``; kind 0 constant (p0 = m1),
  kind 1 exponential (p0 = final, p1 = amplitude, p2 = rate)
* ``sp`` virtual-operator parameters, ``SUBJECT_FIELDS`` (= ``operator_model.OPERATOR_FIELDS``)
* ``out`` a ``(9, n + 1)`` array whose rows are ``SIGNALS``.

One implementation of a step: ``_step`` (after ``_source_force``, ``_ctrl`` =
``_ctrl_pre`` + 4 x ``_ctrl_rate`` + ``_ctrl_post``, ``_servo``, ``_step_post``), all on
scalars. ``run_trial`` calls it per sample, and the public per-step functions
(``controller_sample``, ``servo_advance``, ``subject_force``, ``mass_sample``) unpack the
packed vectors and call the same pieces. The batch (metrics only) runs ``LANES`` trials
per worker with the step's arithmetic written branch-free over the lanes, which LLVM
vectorises; every select reproduces the branch of ``_step`` it stands for. Every path
gives the same numbers (bit for bit, tested).
"""

from __future__ import annotations

import math

import numpy as np
from numba import get_num_threads, njit, prange
from numba.core import types as _nbtypes
from numba.extending import intrinsic

from .operator_model import OPERATOR_FIELDS


def _kernel(**options):
    # Every compiled function of the package: cached, with numpy's error model. They all
    # live in this file because numba's on-disk cache is invalidated per source file: a
    # function inlined from another file would keep its old machine code here after an
    # edit. Under numpy's error model a float division by zero gives inf/nan (which a
    # run's non-finite check turns into a fault; the parameters' validation rules it out
    # anyway) instead of a zero test and a ZeroDivisionError branch before every
    # division, which would keep LLVM from treating the arithmetic as straight-line code.
    return njit(cache=True, error_model="numpy", **options)


__all__ = [
    "SIGNALS",
    "SUBJECT_FIELDS",
    "METRIC_FIELDS",
    "FAULT_NONE",
    "FAULT_NONFINITE",
    "FAULT_STROKE",
    "FAULT_UNSTABLE",
    "controller_sample",
    "servo_advance",
    "subject_force",
    "operator_start",
    "mass_sample",
    "run_trial",
    "trial_metrics_kernel",
    "run_batch",
    "run_batch_parallel",
]

SIGNALS = ("t", "force", "xd", "vd", "x", "v", "vc", "m1", "a")
SUBJECT_FIELDS = OPERATOR_FIELDS
METRIC_FIELDS = (
    "peak_load_force",
    "time_peak_load_force",
    "peak_velocity",
    "time_peak_velocity",
    "peak_acceleration",
    "time_peak_acceleration",
    "peak_displacement",
    "time_peak_displacement",
    "lag_plf_to_peak_displacement",
    "final_displacement",
    "movement_onset",
    "duration",
    "n_samples",
)
N_METRICS = len(METRIC_FIELDS)

FAULT_NONE = 0
FAULT_NONFINITE = 1
FAULT_STROKE = 2
FAULT_UNSTABLE = 3

# Flush-to-zero rule (docs/model.md, "Numerical notes"): after every step, a state whose
# magnitude is below FLUSH is set to exactly 0.0, so decaying states never enter the
# subnormal range (< 2.2e-308) where x86 arithmetic is ~10x slower. 1e-200 is far below
# any physically meaningful value, so no output changes within any tolerance.
FLUSH = 1e-200

# tanh without a libm call: exactly +-1 for |z| >= 22 (as libm), |z| itself below 2**-55,
# Cephes' rational approximation for |z| < 0.625 and, above, (1 - e) / (1 + e) with
# e = exp(-2|z|) from Cephes' exp (Cody-Waite reduction, a Pade form, 2**n by a bitcast),
# both merged into one division. Within 3 ulp of numpy's tanh (tested). Inline
# arithmetic rather than calls to exp/expm1: the step evaluates four of these, and a call
# is a barrier to the compiler (docs/decisions/0001-tanh-without-libm.md).
_TANH_SAT = 22.0
# Below 2**-55, tanh(z) = z - z**3/3 + ... rounds to z, and the rational branch gives
# exactly |z| (tested); after the release vd decays through hundreds of decades, most of
# them in this range, and the shortcut keeps z * z there out of the subnormal range.
_TANH_TINY = 2.0**-55
_TANH_SMALL = 0.625
# Cephes tanh.c (|x| < 0.625): tanh x = x + x^3 P(x^2) / Q(x^2)
_TP0, _TP1, _TP2 = -9.64399179425052238628e-1, -9.92877231001918586564e1, -1.61468768441708447952e3
_TQ0, _TQ1, _TQ2 = 1.12811678491632931402e2, 2.23548839060100448583e3, 4.84406305325125486048e3
# Cephes exp.c: x = n ln2 + r (ln2 = C1 + C2), exp(r) = 1 + 2 r P(r^2) / (Q(r^2) - r P(r^2))
_LOG2E = 1.4426950408889634
_LN2_HI = 6.93145751953125e-1
_LN2_LO = 1.42860682030941723212e-6
_EP0, _EP1, _EP2 = 1.26177193074810590878e-4, 3.02994407707441961300e-2, 9.99999999999999999910e-1
_EQ0, _EQ1, _EQ2, _EQ3 = (
    3.00198505138664455042e-6,
    2.52448340349684104192e-3,
    2.27265548208155028766e-1,
    2.00000000000000000009e0,
)
# x * log2(e) + 1.5 * 2**52 rounds to an integer n held in the low mantissa bits
_ROUND_SHIFT = 6755399441055744.0
# The 1/6 of the RK4 updates as a product (a rounding-level change, the same in every
# path): a division's latency would sit on each step's dependency chain
_SIXTH = 1.0 / 6.0


@intrinsic
def _bits_to_float(typingctx, x):
    # the int64's bits read as a float64 (no conversion)
    sig = _nbtypes.float64(_nbtypes.int64)

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], context.get_value_type(_nbtypes.float64))

    return sig, codegen


@intrinsic
def _float_to_bits(typingctx, x):
    # the float64's bits read as an int64 (no conversion)
    sig = _nbtypes.int64(_nbtypes.float64)

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], context.get_value_type(_nbtypes.int64))

    return sig, codegen


@_kernel(inline="always")
def _tanh_small(az):
    # tanh(az) for 0 <= az < 0.625
    s = az * az
    return az + az * s * ((_TP0 * s + _TP1) * s + _TP2) / (((s + _TQ0) * s + _TQ1) * s + _TQ2)


@_kernel(inline="always")
def _tanh_large(az):
    # tanh(az) for 0.625 <= az < 22: e = exp(x), x = -2 az = n ln2 + r, e = 2**n (q + p) / (q - p)
    x = -2.0 * az
    kd = x * _LOG2E + _ROUND_SHIFT
    n = kd - _ROUND_SHIFT
    r = (x - n * _LN2_HI) - n * _LN2_LO
    rr = r * r
    p = r * ((_EP0 * rr + _EP1) * rr + _EP2)
    q = ((_EQ0 * rr + _EQ1) * rr + _EQ2) * rr + _EQ3
    # 2**n: the exponent field n + 1023 (n from kd's low bits; the shift drops the rest)
    se = _bits_to_float((_float_to_bits(kd) + 1023) << 52) * (q + p)
    qm = q - p
    return (qm - se) / (qm + se)


@_kernel(inline="always")
def _tanh(z):
    az = abs(z)
    if az >= _TANH_SAT:
        t = 1.0
    elif az < _TANH_TINY:
        t = az
    elif az < _TANH_SMALL:
        t = _tanh_small(az)
    else:
        t = _tanh_large(az)
    return t if z >= 0.0 else -t


@_kernel(inline="always")
def _flush(s):
    # Flush-to-zero rule, see FLUSH.
    if abs(s) < FLUSH:
        return 0.0
    return s


@_kernel(inline="always")
def _m1_at(lv, t, triggered, t_on):
    return _m1s(lv[0], lv[1], lv[2], lv[3], t, triggered, t_on)


@_kernel(inline="always")
def _m1s(kind, p0, p1, p2, t, triggered, t_on):
    # m1(t) of the packed law, on scalars (no arrays in the hot loop: no refcounting)
    if kind == 0.0:
        return p0
    if not triggered:
        return p0 + p1
    return p0 + p1 * math.exp(-p2 * (t - t_on))


@_kernel(inline="always")
def _ctrl_pre(dt, gain, kind, p0, p1, p2, thr, im1, k, f, xd, vd, x, triggered, t_on):
    # controller sample, steps 2-3: command, trigger, m1 at the three RK4 times; whether
    # the RK4 of step 4 is trivial (vd = 0 and f = 0: every stage is exactly +-0, tanh(0)
    # = 0, so xd1 = xd and vd1 = 0 -- an exact shortcut).
    t = k * dt
    vc = vd + gain * (xd - x)  # Eq. 6, held over the step
    if kind == 1.0 and not triggered and abs(vc) > thr:
        triggered = True
        t_on = t
    m1a = _m1s(kind, p0, p1, p2, t, triggered, t_on)
    trivial = vd == 0.0 and f == 0.0
    if kind == 0.0 or trivial:
        ia = im1  # 1/m1, precomputed (unused when trivial)
        ib = ia
        ic = ia
    else:
        ia = 1.0 / m1a
        ib = 1.0 / _m1s(kind, p0, p1, p2, t + dt / 2, triggered, t_on)
        ic = 1.0 / _m1s(kind, p0, p1, p2, t + dt, triggered, t_on)
    return vc, m1a, triggered, t_on, trivial, ia, ib, ic


@_kernel(inline="always")
def _ctrl_rate(f, r, ive, y, im):
    # dvd/dt at velocity y (Eq. 2-5), f held; divisions by m1 and v_eps as products with
    # reciprocals (a rounding-level difference, and the same in every code path)
    return (f - r * _tanh(y * ive)) * im


@_kernel(inline="always")
def _ctrl_post(dt, xd, vd, y2, y3, y4, k1v, k2v, k3v, k4v):
    # RK4 update of (xd, vd) from the stages (k1x = vd, k2x = y2, k3x = y3, k4x = y4)
    xd1 = xd + dt * (vd + 2 * y2 + 2 * y3 + y4) * _SIXTH
    vd1 = vd + dt * (k1v + 2 * k2v + 2 * k3v + k4v) * _SIXTH
    return _flush(xd1), _flush(vd1)


@_kernel(inline="always")
def _ctrl(dt, gain, r, ive, kind, p0, p1, p2, thr, im1, k, f, xd, vd, x, triggered, t_on):
    # controller_sample on scalars: pv[0], pv[1], pv[10], pv[9] and lv[0..5]; classical
    # RK4 on (xd, vd) with f held. The batch kernel runs the same pieces, stage by stage
    # across its lanes.
    vc, m1a, triggered, t_on, trivial, ia, ib, ic = _ctrl_pre(
        dt, gain, kind, p0, p1, p2, thr, im1, k, f, xd, vd, x, triggered, t_on
    )
    if trivial:
        return vc, m1a, _flush(xd), 0.0, triggered, t_on
    k1v = _ctrl_rate(f, r, ive, vd, ia)
    y2 = vd + dt * k1v / 2
    k2v = _ctrl_rate(f, r, ive, y2, ib)
    y3 = vd + dt * k2v / 2
    k3v = _ctrl_rate(f, r, ive, y3, ib)
    y4 = vd + dt * k3v
    k4v = _ctrl_rate(f, r, ive, y4, ic)
    xd1, vd1 = _ctrl_post(dt, xd, vd, y2, y3, y4, k1v, k2v, k3v, k4v)
    return vc, m1a, xd1, vd1, triggered, t_on


@_kernel()
def controller_sample(pv, lv, k, f, xd, vd, x, triggered, t_on):
    """One controller sample (docs/model.md steps 2-4).

    Parameters
    ----------
    pv, lv : numpy.ndarray
        Packed rig parameters and mass law.
    k : int
        Sample index, ``t_k = k * dt``.
    f : float
        Load force sample f_k, N.
    xd, vd : float
        Controller state at t_k.
    x : float
        Slider position sample x_k, m.
    triggered : bool
        Whether the exponential law has triggered.
    t_on : float
        Trigger time (ignored while not triggered).

    Returns
    -------
    tuple
        ``(vc_k, m1(t_k), xd_{k+1}, vd_{k+1}, triggered, t_on)``.
    """
    return _ctrl(
        pv[0], pv[1], pv[10], pv[9], lv[0], lv[1], lv[2], lv[3], lv[4], lv[5], k, f, xd, vd, x, triggered, t_on
    )


@_kernel(inline="always")
def _servo(dt, itau, x, v, vc):
    # servo_advance on scalars: pv[0], pv[8]
    k1x = v
    k1v = (vc - v) * itau
    y2 = v + dt * k1v / 2
    k2x = y2
    k2v = (vc - y2) * itau
    y3 = v + dt * k2v / 2
    k3x = y3
    k3v = (vc - y3) * itau
    y4 = v + dt * k3v
    k4x = y4
    k4v = (vc - y4) * itau
    x1 = x + dt * (k1x + 2 * k2x + 2 * k3x + k4x) * _SIXTH
    v1 = v + dt * (k1v + 2 * k2v + 2 * k3v + k4v) * _SIXTH
    return _flush(x1), _flush(v1)


@_kernel()
def servo_advance(pv, x, v, vc):
    """One servo step (docs/model.md step 5): RK4 on (x, v) with vc held.

    Parameters
    ----------
    pv : numpy.ndarray
        Packed rig parameters.
    x, v : float
        Slider state at t_k.
    vc : float
        Held velocity command.

    Returns
    -------
    tuple
        ``(x_{k+1}, v_{k+1})``.
    """
    return _servo(pv[0], pv[8], x, v, vc)


# --- the virtual operator (sim_backend.operator_model describes it) ----------------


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


@_kernel()
def operator_start(sp, dt):
    """A fresh operator state for one trial (``operator_model.OPERATOR_STATE``).

    Parameters
    ----------
    sp : numpy.ndarray
        Packed operator parameters, ``SUBJECT_FIELDS``.
    dt : float
        Sample period, s.

    Returns
    -------
    numpy.ndarray
        ``[phase 0, percept -1 (no contact yet), release time inf, percept weight]``.
    """
    out = np.empty(4)
    out[0] = 0.0
    out[1] = -1.0
    out[2] = math.inf
    out[3] = _alpha(sp[9], dt)
    return out


@_kernel()
def subject_force(sp, state, t, dt, x, v, m1_prev):
    """One sample of the virtual operator (the Python-side path of a simulated rig).

    The same arithmetic as the kernel's closed loop (``operator_model._operator_force``).

    Parameters
    ----------
    sp : numpy.ndarray
        Packed operator parameters, ``SUBJECT_FIELDS``.
    state : numpy.ndarray
        ``operator_model.OPERATOR_STATE``, updated in place.
    t, dt : float
        Sample time and period, s.
    x, v : float
        Slider position (m) and velocity (m/s) at the sample.
    m1_prev : float
        Inertia m1 of the previous sample, kg.

    Returns
    -------
    float
        Load force f_k, N.
    """
    f, s, p, trel = _operator_force(
        t, dt, x, v, m1_prev, state[0], state[1], state[2], state[3],
        sp[0], sp[1], sp[2], sp[3], sp[4], sp[5], sp[6], sp[7], sp[8], sp[10], sp[11],
    )  # fmt: skip
    state[0] = s
    state[1] = p
    state[2] = trel
    return f


@_kernel()
def mass_sample(lv, k, dt, vc, triggered, t_on):
    """m1 at sample k given its command, as the controller finds it (docs/model.md step 3).

    A simulated rig uses it to know the inertia the operator feels.

    Parameters
    ----------
    lv : numpy.ndarray
        Packed mass law.
    k : int
        Sample index.
    dt : float
        Sample period, s.
    vc : float
        The command vc_k of the sample, m/s.
    triggered : bool
        Whether the exponential law has triggered before this sample.
    t_on : float
        Trigger time (ignored while not triggered).

    Returns
    -------
    tuple
        ``(m1(t_k), triggered, t_on)`` after this sample.
    """
    t = k * dt
    kind = lv[0]
    if kind == 1.0 and not triggered and abs(vc) > lv[4]:
        triggered = True
        t_on = t
    return _m1s(kind, lv[1], lv[2], lv[3], t, triggered, t_on), triggered, t_on


# Status of one step (returned by _step): go on, or why the trial's loop ends there.
_ST_GO = 0
_ST_NONFINITE = 1  # = FAULT_NONFINITE
_ST_STROKE = 2  # = FAULT_STROKE
_ST_FIXED = 3  # exact fixed point reached: every later sample repeats this state
_ST_END = 4  # k == n: last sample written


@_kernel(inline="always")
def _source_force(
    mode, ftr, t, dt, x, v, m1_prev, s, p, trel, alpha, sp0, sp1, sp2, sp3, sp4, sp5, sp6, sp7, sp8, sp10, sp11
):
    # f_k (docs/model.md step 1): the trace's sample ftr (mode 0) or the virtual
    # operator's force from the sampled x_k, v_k and the previous m1 (mode 1), with the
    # operator's state after the sample
    if mode == 0:
        return ftr, s, p, trel
    return _operator_force(
        t, dt, x, v, m1_prev, s, p, trel, alpha, sp0, sp1, sp2, sp3, sp4, sp5, sp6, sp7, sp8, sp10, sp11
    )


@_kernel(inline="always")
def _t_quiet(mode, nf, dt, trel, ramp):
    # time from which the source's force is exactly 0 for good (inf while unknown)
    if mode == 0:
        return nf * dt
    return trel + ramp


@_kernel(inline="always")
def _step_post(dt, itau, stroke, k, n, t_quiet, f, xd, vd, x, v, vc, xd1, vd1, rest):
    # Step k after the controller (docs/model.md step 5 and the run's checks): a_k, the servo
    # (skipped from rest, exactly 0 -> 0), and the status (_ST_*).
    a = (vc - v) * itau
    x1 = x
    v1 = v
    if k >= n:
        status = _ST_END
    else:
        if rest:
            x1 = 0.0
            v1 = 0.0
        else:
            x1, v1 = _servo(dt, itau, x, v, vc)
        if not (math.isfinite(xd1) and math.isfinite(vd1) and math.isfinite(x1) and math.isfinite(v1)):
            status = _ST_NONFINITE
        elif abs(x1) > stroke:
            status = _ST_STROKE
        elif f == 0.0 and vd == 0.0 and vd1 == 0.0 and xd1 == xd and x1 == x and v1 == v and (k + 1) * dt >= t_quiet:
            # Exact shortcut: a fixed point with vd = 0 and the force 0 for good; every
            # later step maps the state to itself (all RK4 stages of the controller are
            # 0 whatever m1 is, the servo map is time-invariant), so only t and m1 change.
            status = _ST_FIXED
        else:
            status = _ST_GO
    return a, x1, v1, status


@_kernel(inline="always")
def _step(dt, gain, itau, r, ive, stroke, kind, p0, p1, p2, thr, im1, f, k, n, t_quiet, xd, vd, x, v, triggered, t_on):
    # One step k of the model (docs/model.md steps 1-5): the only implementation, shared by
    # run_trial (all samples) and the batch kernels (metrics only). Returns the outputs
    # of sample k, the state at k + 1 and a status (_ST_*). The state at k + 1 is only
    # meaningful for _ST_GO and _ST_FIXED (then it equals the state at k).
    # Scalars only (pv, lv unpacked by the caller; f = f_k from _source_force): no array
    # references in the hot loop, so no refcounting per step.
    t = k * dt
    at_rest = f == 0.0 and xd == 0.0 and vd == 0.0 and x == 0.0 and v == 0.0
    if at_rest and not triggered:
        # Exact shortcut: from rest with zero force every RK4 stage is exactly 0,
        # so the step maps 0 -> 0 (vc = 0, no trigger); skip the arithmetic.
        vc = 0.0
        m1k = _m1s(kind, p0, p1, p2, t, triggered, t_on)
        xd1 = 0.0
        vd1 = 0.0
    else:
        vc, m1k, xd1, vd1, triggered, t_on = _ctrl(
            dt, gain, r, ive, kind, p0, p1, p2, thr, im1, k, f, xd, vd, x, triggered, t_on
        )
    a, x1, v1, status = _step_post(
        dt, itau, stroke, k, n, t_quiet, f, xd, vd, x, v, vc, xd1, vd1, at_rest and not triggered
    )
    return f, vc, m1k, a, xd1, vd1, x1, v1, triggered, t_on, status


@_kernel()
def run_trial(pv, lv, mode, fs, sp, n, out):
    """Run one trial of n steps, writing samples 0..n into ``out``.

    Parameters
    ----------
    pv, lv : numpy.ndarray
        Packed rig parameters and mass law.
    mode : int
        0: force from the trace ``fs`` (0 past its end); 1: virtual subject ``sp``.
    fs : numpy.ndarray
        Force samples (mode 0).
    sp : numpy.ndarray
        Subject parameters (mode 1).
    n : int
        Number of steps.
    out : numpy.ndarray
        ``(9, >= n + 1)`` output, rows ``SIGNALS``.

    Returns
    -------
    tuple
        ``(n_samples, fault_code, fault_step, t_on)``; ``t_on`` is NaN if the law
        never triggered; ``fault_step`` is the first sample whose state was invalid.
    """
    dt = pv[0]
    nf = fs.shape[0]
    xd = 0.0
    vd = 0.0
    x = 0.0
    v = 0.0
    triggered = False
    t_on = 0.0
    code = 0
    k = 0
    gain, itau, r, ive, stroke = pv[1], pv[8], pv[10], pv[9], pv[7]
    kind, p0, p1, p2, thr, im1 = lv[0], lv[1], lv[2], lv[3], lv[4], lv[5]
    # the operator's parameters and state (unused for a trace: sp may be shorter then)
    sp0 = sp1 = sp2 = sp3 = sp4 = sp5 = sp6 = sp7 = sp8 = sp10 = sp11 = 0.0
    alpha = 0.0
    if mode == 1:
        sp0, sp1, sp2, sp3, sp4, sp5, sp6, sp7, sp8 = sp[0], sp[1], sp[2], sp[3], sp[4], sp[5], sp[6], sp[7], sp[8]
        sp10, sp11 = sp[10], sp[11]
        alpha = _alpha(sp[9], dt)
    s_op = 0.0
    p_op = -1.0
    trel = math.inf
    m1_prev = _m1s(kind, p0, p1, p2, 0.0, False, 0.0)
    while True:
        ftr = fs[k] if (mode == 0 and k < nf) else 0.0
        f, s_op, p_op, trel = _source_force(
            mode, ftr, k * dt, dt, x, v, m1_prev, s_op, p_op, trel, alpha,
            sp0, sp1, sp2, sp3, sp4, sp5, sp6, sp7, sp8, sp10, sp11,
        )  # fmt: skip
        t_quiet = _t_quiet(mode, nf, dt, trel, sp6)
        f, vc, m1k, a, xd1, vd1, x1, v1, triggered, t_on, status = _step(
            dt, gain, itau, r, ive, stroke, kind, p0, p1, p2, thr, im1, f, k, n, t_quiet, xd, vd, x, v, triggered, t_on
        )
        m1_prev = m1k
        out[0, k] = k * dt
        out[1, k] = f
        out[2, k] = xd
        out[3, k] = vd
        out[4, k] = x
        out[5, k] = v
        out[6, k] = vc
        out[7, k] = m1k
        out[8, k] = a
        if status == _ST_GO:
            xd = xd1
            vd = vd1
            x = x1
            v = v1
            k += 1
            continue
        if status == _ST_FIXED:
            for j in range(k + 1, n + 1):
                tj = j * dt
                out[0, j] = tj
                out[1, j] = 0.0
                out[2, j] = xd
                out[3, j] = vd
                out[4, j] = x
                out[5, j] = v
                out[6, j] = vc
                out[7, j] = _m1_at(lv, tj, triggered, t_on)
                out[8, j] = a
            k = n
        elif status != _ST_END:
            code = status
        break
    if not triggered:
        t_on = np.nan
    fault_step = k + 1 if code != 0 else -1
    return k + 1, code, fault_step, t_on


@_kernel()
def _argmax_abs(y, m):
    best = -1.0
    idx = 0
    for i in range(m):
        a = abs(y[i])
        if a > best:
            best = a
            idx = i
    return best, idx


@_kernel()
def trial_metrics_kernel(t, f, x, v, a, m, res):
    """Trial metrics from the first m samples into ``res`` (``METRIC_FIELDS``).

    Peaks are of absolute values, at their first sample; the movement onset is the
    first sample with ``|v| > 5 %`` of the peak velocity (NaN if the slider never moves).

    Parameters
    ----------
    t, f, x, v, a : numpy.ndarray
        Time, load force, slider position, velocity and acceleration samples.
    m : int
        Number of samples to use (>= 1).
    res : numpy.ndarray
        Output of length ``len(METRIC_FIELDS)``.

    Returns
    -------
    None
        ``res`` is filled in place.
    """
    pf, i_f = _argmax_abs(f, m)
    pvel, i_v = _argmax_abs(v, m)
    pa, i_a = _argmax_abs(a, m)
    pd, i_d = _argmax_abs(x, m)
    res[0] = pf
    res[1] = t[i_f]
    res[2] = pvel
    res[3] = t[i_v]
    res[4] = pa
    res[5] = t[i_a]
    res[6] = pd
    res[7] = t[i_d]
    res[8] = t[i_d] - t[i_f]
    res[9] = x[m - 1]
    onset = np.nan
    if pvel > 0.0:
        thr = 0.05 * pvel
        for i in range(m):
            if abs(v[i]) > thr:
                onset = t[i]
                break
    res[10] = onset
    res[11] = t[m - 1] - t[0]
    res[12] = m


# --- the batch: LANES trials in flight per worker, their arithmetic vectorised ---------
#
# Each worker keeps LANES trials in flight, each at its own sample. A step of all lanes
# is three passes: a scalar pass for what needs a library call or a gather (the
# operator's percept and pace, its release weight, a trace's sample, the exponential
# law's m1), four loops over the lanes for the arithmetic (the operator's force, the
# controller's four RK4 stages, the servo, the checks and the running peaks), which LLVM
# vectorises (AVX2: four lanes an instruction), and a scalar pass that ends and starts
# trials. The vector loops are branch-free: every select reproduces the branch of the
# scalar step (_step, _tanh) it stands for, so each lane's numbers are run_trial's
# (tested bit for bit). Lane data live in two flat arrays, W (state and work) and C
# (constants), row r of lane j at r * LANES + j: constant offsets from one base, so
# LLVM needs no run-time alias checks between rows.
LANES = 16

# W rows: state, running peaks (value, sample index), the step's work values
(_XD, _VD, _X, _V, _SOP, _POP, _TREL, _M1P, _TQ,
 _PF, _PVL, _PAC, _PDS, _IPF, _IPV, _IPA, _IPD,
 _OM, _RW, _FTR, _IA, _IB, _IC, _M1A, _STAT, _T, _KK, _NN, _XK, _VK,
 _F, _K1, _K2, _K3, _Y2, _Y3, _Y4) = range(37)  # fmt: skip
_NW = 37
# C rows: per-lane constants (rig, operator)
(_CDT, _CGAIN, _CITAU, _CR, _CIVE, _CSTROKE, _CMODE, _CONSET, _CIT, _CD, _CK, _CB, _CHOLD, _CRAMP,
 _CRFF, _CIVFF) = range(16)  # fmt: skip
_NC = 16
# L rows (scalar pass): law kind, p0, p1, p2, threshold, 1/m1; operator expected inertia,
# vigor exponent, percept weight
_NLC = 9


@_kernel(inline="always")
def _tanh_vec(z):
    # _tanh without branches, for the vector loops: both of its arithmetic branches are
    # computed (each on an argument in its own range, so the other lanes' values neither
    # under- nor overflow: subnormal arithmetic is slow) and merged into one division,
    # then the result of the branch _tanh takes is selected. The same numbers as _tanh
    # for every z (tested).
    az = abs(z)
    small = az < _TANH_SMALL
    a_s = az if (small and az >= _TANH_TINY) else 0.5
    a_l = az if (not small and az < _TANH_SAT) else 1.0
    s = a_s * a_s
    num_s = a_s * s * ((_TP0 * s + _TP1) * s + _TP2)
    den_s = ((s + _TQ0) * s + _TQ1) * s + _TQ2
    x = -2.0 * a_l
    kd = x * _LOG2E + _ROUND_SHIFT
    n = kd - _ROUND_SHIFT
    r = (x - n * _LN2_HI) - n * _LN2_LO
    rr = r * r
    p = r * ((_EP0 * rr + _EP1) * rr + _EP2)
    q = ((_EQ0 * rr + _EQ1) * rr + _EQ2) * rr + _EQ3
    se = _bits_to_float((_float_to_bits(kd) + 1023) << 52) * (q + p)
    qm = q - p
    num = num_s if small else qm - se
    den = den_s if small else qm + se
    qq = num / den
    t = a_s + qq if small else qq
    t = az if az < _TANH_TINY else t
    t = 1.0 if az >= _TANH_SAT else t
    t = az if az != az else t  # NaN stays NaN, as in _tanh
    return t if z >= 0.0 else -t


@_kernel(inline="always")
def _flush_vec(s):
    # _flush as a select
    return 0.0 if abs(s) < FLUSH else s


@_kernel(inline="always")
def _lane_start(j, i, P, L, modes, fs_len, S, ns, W, C, LC, kk, trial, trig, ton, vbuf):
    # trial i into lane j: its constants, the state at rest, no peaks yet
    dt = P[i, 0]
    mode = modes[i]
    C[_CDT * LANES + j] = dt
    C[_CGAIN * LANES + j] = P[i, 1]
    C[_CITAU * LANES + j] = P[i, 8]
    C[_CR * LANES + j] = P[i, 10]
    C[_CIVE * LANES + j] = P[i, 9]
    C[_CSTROKE * LANES + j] = P[i, 7]
    C[_CMODE * LANES + j] = float(mode)
    C[_CONSET * LANES + j] = S[i, 0]
    C[_CIT * LANES + j] = S[i, 1]
    C[_CD * LANES + j] = S[i, 2]
    C[_CK * LANES + j] = S[i, 3]
    C[_CB * LANES + j] = S[i, 4]
    C[_CHOLD * LANES + j] = S[i, 5]
    C[_CRAMP * LANES + j] = S[i, 6]
    C[_CRFF * LANES + j] = S[i, 10]
    C[_CIVFF * LANES + j] = S[i, 11]
    for q in range(6):
        LC[q, j] = L[i, q]
    LC[6, j] = S[i, 7]
    LC[7, j] = S[i, 8]
    LC[8, j] = _alpha(S[i, 9], dt) if mode == 1 else 0.0
    for q in range(_NW):
        W[q * LANES + j] = 0.0
    W[_POP * LANES + j] = -1.0
    W[_TREL * LANES + j] = math.inf
    W[_M1P * LANES + j] = _m1s(L[i, 0], L[i, 1], L[i, 2], L[i, 3], 0.0, False, 0.0)
    W[_TQ * LANES + j] = _t_quiet(mode, fs_len[i], dt, math.inf, 0.0)
    W[_PF * LANES + j] = -1.0
    W[_PVL * LANES + j] = -1.0
    W[_PAC * LANES + j] = -1.0
    W[_PDS * LANES + j] = -1.0
    W[_NN * LANES + j] = ns[i]
    if L[i, 0] == 0.0:
        # a constant law: m1 and the stages' 1/m1 for the whole trial (the exponential
        # law's are set each step by the scalar pass)
        W[_M1A * LANES + j] = L[i, 1]
        W[_IA * LANES + j] = L[i, 5]
        W[_IB * LANES + j] = L[i, 5]
        W[_IC * LANES + j] = L[i, 5]
    kk[j] = 0
    trial[j] = i
    trig[j] = False
    ton[j] = 0.0
    if mode == 1:
        # An exact shortcut: before the operator's onset every sample is at rest with
        # zero force (s = 0 gives a zero plan, the percept waits for contact), so the
        # lane starts at the onset's sample with the peaks of those samples (0, at
        # sample 0) and their zero velocities kept for the movement onset.
        onset = S[i, 0]
        k0 = max(0, int(onset / dt))
        while k0 * dt < onset:
            k0 += 1
        while k0 > 0 and (k0 - 1) * dt >= onset:
            k0 -= 1
        if 0 < k0 < ns[i]:
            for q in range(k0):
                vbuf[j, q] = 0.0
            kk[j] = k0
            W[_PF * LANES + j] = 0.0
            W[_PVL * LANES + j] = 0.0
            W[_PAC * LANES + j] = 0.0
            W[_PDS * LANES + j] = 0.0


@_kernel(inline="always")
def _lanes_scalar_pass(W, C, LC, kk, trial, trig, ton, fs_flat, fs_off, fs_len):
    # per lane, what needs a library call or a gather, as _operator_force and _ctrl_pre
    # compute it: the percept and the pace, the release weight (RW: 0 none, 1 fading by
    # FTR, 2 let go), a trace's force (FTR), m1 and the 1/m1 of the RK4 stages
    for j in range(LANES):
        i = trial[j]
        if i < 0:
            continue
        k = kk[j]
        dt = C[_CDT * LANES + j]
        t = k * dt
        W[_T * LANES + j] = t
        W[_KK * LANES + j] = k
        if C[_CMODE * LANES + j] == 1.0:
            p = W[_POP * LANES + j]
            if t >= C[_CONSET * LANES + j]:
                m1p = W[_M1P * LANES + j]
                p = m1p if p < 0.0 else p + LC[8, j] * (m1p - p)
            W[_POP * LANES + j] = p
            pace = 1.0
            mexp = LC[6, j]
            if p > mexp:
                pace = (mexp / p) ** LC[7, j]
            W[_OM * LANES + j] = pace * C[_CIT * LANES + j]
            trel = W[_TREL * LANES + j]
            rw = 0.0
            if t >= trel:
                ramp = C[_CRAMP * LANES + j]
                if t < trel + ramp:
                    rw = 1.0
                    W[_FTR * LANES + j] = 0.5 * (1.0 + math.cos(math.pi * (t - trel) / ramp))
                else:
                    rw = 2.0
            W[_RW * LANES + j] = rw
        else:
            W[_RW * LANES + j] = 0.0
            W[_FTR * LANES + j] = fs_flat[fs_off[i] + k] if k < fs_len[i] else 0.0
        kind = LC[0, j]
        if kind == 1.0:
            p0, p1, p2 = LC[1, j], LC[2, j], LC[3, j]
            vc = W[_VD * LANES + j] + C[_CGAIN * LANES + j] * (W[_XD * LANES + j] - W[_X * LANES + j])
            tr = trig[j]
            t_on = ton[j]
            if not tr and abs(vc) > LC[4, j]:
                tr = True
                t_on = t
            trig[j] = tr
            ton[j] = t_on
            m1a = _m1s(kind, p0, p1, p2, t, tr, t_on)
            W[_M1A * LANES + j] = m1a
            W[_IA * LANES + j] = 1.0 / m1a
            W[_IB * LANES + j] = 1.0 / _m1s(kind, p0, p1, p2, t + dt / 2, tr, t_on)
            W[_IC * LANES + j] = 1.0 / _m1s(kind, p0, p1, p2, t + dt, tr, t_on)


@_kernel(inline="always")
def _lanes_vector_pass(W, C):
    # the step's arithmetic for every lane: docs/model.md steps 1-5 as _step computes
    # them, in four loops (one per RK4 stage) whose iterations are independent, so the
    # CPU overlaps their latency
    for j in range(LANES):
        dt = C[_CDT * LANES + j]
        t = W[_T * LANES + j]
        x = W[_X * LANES + j]
        v = W[_V * LANES + j]
        vd = W[_VD * LANES + j]
        # step 1: the operator's force (_operator_force) or the trace's sample
        s = W[_SOP * LANES + j]
        om = W[_OM * LANES + j]
        p = W[_POP * LANES + j]
        D = C[_CD * LANES + j]
        s2 = s * s
        xp = D * s2 * s * (10.0 - 15.0 * s + 6.0 * s2)
        vp = D * om * s2 * (30.0 - 60.0 * s + 30.0 * s2)
        ap = D * om * om * s * (60.0 - 180.0 * s + 120.0 * s2)
        ff = vp * C[_CIVFF * LANES + j]
        ff = 1.0 if ff > 1.0 else ff
        mf = p if p > 0.0 else 0.0
        fo = mf * ap + C[_CRFF * LANES + j] * ff + C[_CK * LANES + j] * (xp - x) + C[_CB * LANES + j] * (vp - v)
        rw = W[_RW * LANES + j]
        fo = fo * W[_FTR * LANES + j] if rw == 1.0 else fo
        fo = 0.0 if rw == 2.0 else fo
        closed_loop = C[_CMODE * LANES + j] == 1.0
        f = fo if closed_loop else W[_FTR * LANES + j]
        W[_F * LANES + j] = f
        adv = t >= C[_CONSET * LANES + j] and s < 1.0
        s_new = s + om * dt
        done = adv and s_new >= 1.0
        s_new = 1.0 if done else s_new
        W[_SOP * LANES + j] = s_new if adv else s
        trel = t + C[_CHOLD * LANES + j] if done else W[_TREL * LANES + j]
        W[_TREL * LANES + j] = trel
        W[_TQ * LANES + j] = trel + C[_CRAMP * LANES + j] if closed_loop else W[_TQ * LANES + j]
        # step 4, the controller's first RK4 stage
        k1v = (f - C[_CR * LANES + j] * _tanh_vec(vd * C[_CIVE * LANES + j])) * W[_IA * LANES + j]
        W[_K1 * LANES + j] = k1v
        W[_Y2 * LANES + j] = vd + dt * k1v / 2
    for j in range(LANES):
        f = W[_F * LANES + j]
        k2v = (f - C[_CR * LANES + j] * _tanh_vec(W[_Y2 * LANES + j] * C[_CIVE * LANES + j])) * W[_IB * LANES + j]
        W[_K2 * LANES + j] = k2v
        W[_Y3 * LANES + j] = W[_VD * LANES + j] + C[_CDT * LANES + j] * k2v / 2
    for j in range(LANES):
        f = W[_F * LANES + j]
        k3v = (f - C[_CR * LANES + j] * _tanh_vec(W[_Y3 * LANES + j] * C[_CIVE * LANES + j])) * W[_IB * LANES + j]
        W[_K3 * LANES + j] = k3v
        W[_Y4 * LANES + j] = W[_VD * LANES + j] + C[_CDT * LANES + j] * k3v
    for j in range(LANES):
        dt = C[_CDT * LANES + j]
        xd = W[_XD * LANES + j]
        vd = W[_VD * LANES + j]
        x = W[_X * LANES + j]
        v = W[_V * LANES + j]
        f = W[_F * LANES + j]
        y2 = W[_Y2 * LANES + j]
        y3 = W[_Y3 * LANES + j]
        y4 = W[_Y4 * LANES + j]
        k4v = (f - C[_CR * LANES + j] * _tanh_vec(y4 * C[_CIVE * LANES + j])) * W[_IC * LANES + j]
        k1v = W[_K1 * LANES + j]
        k2v = W[_K2 * LANES + j]
        k3v = W[_K3 * LANES + j]
        xd1 = _flush_vec(xd + dt * (vd + 2 * y2 + 2 * y3 + y4) * _SIXTH)
        vd1 = _flush_vec(vd + dt * (k1v + 2 * k2v + 2 * k3v + k4v) * _SIXTH)
        # step 2's command and step 5, the servo (_servo)
        vc = vd + C[_CGAIN * LANES + j] * (xd - x)
        itau = C[_CITAU * LANES + j]
        a = (vc - v) * itau
        s1 = (vc - v) * itau
        z2 = v + dt * s1 / 2
        s2 = (vc - z2) * itau
        z3 = v + dt * s2 / 2
        s3 = (vc - z3) * itau
        z4 = v + dt * s3
        s4 = (vc - z4) * itau
        x1 = _flush_vec(x + dt * (v + 2 * z2 + 2 * z3 + z4) * _SIXTH)
        v1 = _flush_vec(v + dt * (s1 + 2 * s2 + 2 * s3 + s4) * _SIXTH)
        # the status, as _step_post finds it
        k = W[_KK * LANES + j]
        end = k >= W[_NN * LANES + j]
        finite = abs(xd1) < math.inf and abs(vd1) < math.inf and abs(x1) < math.inf and abs(v1) < math.inf
        quiet = W[_T * LANES + j] + dt >= W[_TQ * LANES + j]
        fixed = f == 0.0 and vd == 0.0 and vd1 == 0.0 and xd1 == xd and x1 == x and v1 == v and quiet
        st = float(_ST_GO)
        st = float(_ST_FIXED) if fixed else st
        st = float(_ST_STROKE) if abs(x1) > C[_CSTROKE * LANES + j] else st
        st = float(_ST_NONFINITE) if not finite else st
        st = float(_ST_END) if end else st
        W[_STAT * LANES + j] = st
        # running peaks: the first sample of the largest |value|
        af = abs(f)
        up = af > W[_PF * LANES + j]
        W[_PF * LANES + j] = af if up else W[_PF * LANES + j]
        W[_IPF * LANES + j] = k if up else W[_IPF * LANES + j]
        av = abs(v)
        up = av > W[_PVL * LANES + j]
        W[_PVL * LANES + j] = av if up else W[_PVL * LANES + j]
        W[_IPV * LANES + j] = k if up else W[_IPV * LANES + j]
        aa = abs(a)
        up = aa > W[_PAC * LANES + j]
        W[_PAC * LANES + j] = aa if up else W[_PAC * LANES + j]
        W[_IPA * LANES + j] = k if up else W[_IPA * LANES + j]
        ax = abs(x)
        up = ax > W[_PDS * LANES + j]
        W[_PDS * LANES + j] = ax if up else W[_PDS * LANES + j]
        W[_IPD * LANES + j] = k if up else W[_IPD * LANES + j]
        W[_XK * LANES + j] = x
        W[_VK * LANES + j] = v
        # the state at k + 1 (the last sample keeps its own)
        W[_XD * LANES + j] = xd if end else xd1
        W[_VD * LANES + j] = vd if end else vd1
        W[_X * LANES + j] = x if end else x1
        W[_V * LANES + j] = v if end else v1
        W[_M1P * LANES + j] = W[_M1A * LANES + j]


@_kernel()
def _settled(W, C, LC, j, triggered):
    # An exact shortcut of the metrics-only batch: after the operator has let go for
    # good, the state decays toward its fixed point and, long before vd reaches the flush
    # threshold, x and xd stop changing in floating point. From then on no sample can
    # change a metric, and the rest of the trial need not be run. With the force 0 for
    # good, |vd| decays monotonically (the RK4 factor of the linearised resistance is in
    # (0, 1) inside the stable region), so the command is bounded by |vd| + G |xd - x|
    # and the servo's velocity by that or its own size (its RK4 factor is in (0, 1) too):
    # vb. If every later step moves x and xd by less than a quarter of their spacing,
    # neither changes again, and if vb stays below the peak velocity (and 2 vb / tau
    # below the peak acceleration, and the law's threshold while it has not triggered),
    # no peak, time, onset or trigger changes. The batch then records the trial as
    # ending at a fixed point: n + 1 samples, the final displacement x (tested against
    # full runs).
    dt = C[_CDT * LANES + j]
    if not (W[_F * LANES + j] == 0.0 and W[_T * LANES + j] + dt >= W[_TQ * LANES + j]):
        return False
    x = W[_X * LANES + j]
    xd = W[_XD * LANES + j]
    if not (x == W[_XK * LANES + j] and x != 0.0):
        return False
    vd = abs(W[_VD * LANES + j])
    vb = 1.01 * max(abs(W[_V * LANES + j]), vd + C[_CGAIN * LANES + j] * abs(xd - x))
    if not (dt * vb < 0.25 * _spacing(x) and dt * 1.01 * vd < 0.25 * _spacing(xd)):
        return False
    if not (vb < W[_PVL * LANES + j] and 2.0 * vb * C[_CITAU * LANES + j] < W[_PAC * LANES + j]):
        return False
    return triggered or LC[0, j] == 0.0 or vb < LC[4, j]


@_kernel(inline="always")
def _spacing(x):
    # the distance from |x| to the next float up
    ax = abs(x)
    return _bits_to_float(_float_to_bits(ax) + 1) - ax


@_kernel()
def _run_lanes(tasks, P, L, modes, fs_flat, fs_off, fs_len, S, ns, vbuf, out_m, out_code, out_step, out_ton):
    # Metrics-only run of the trials ``tasks``, LANES of them in flight (a finished lane
    # takes the next trial). Only v is kept per sample (for the movement onset); after a
    # fixed point nothing is filled (those samples repeat sample k with f = 0: no peak or
    # onset changes).
    ntask = tasks.shape[0]
    W = np.zeros(_NW * LANES)
    C = np.zeros(_NC * LANES)
    LC = np.zeros((_NLC, LANES))
    kk = np.zeros(LANES, dtype=np.int64)
    trial = np.full(LANES, -1, dtype=np.int64)
    trig = np.zeros(LANES, dtype=np.bool_)
    ton = np.zeros(LANES)
    nxt = 0
    active = 0
    for j in range(LANES):
        if nxt < ntask:
            _lane_start(j, tasks[nxt], P, L, modes, fs_len, S, ns, W, C, LC, kk, trial, trig, ton, vbuf)
            nxt += 1
            active += 1
        else:
            W[_NN * LANES + j] = -1.0  # an idle lane: computed, never read
            C[_CDT * LANES + j] = 1e-3
    while active > 0:
        _lanes_scalar_pass(W, C, LC, kk, trial, trig, ton, fs_flat, fs_off, fs_len)
        _lanes_vector_pass(W, C)
        for j in range(LANES):
            i = trial[j]
            if i < 0:
                continue
            k = kk[j]
            vbuf[j, k] = W[_VK * LANES + j]
            st = W[_STAT * LANES + j]
            if st == _ST_GO:
                # a settled trial ends here (checked every 32nd sample once the force is
                # off for good: the check costs a call, and a trial that has settled stays so)
                quiet = W[_F * LANES + j] == 0.0 and W[_T * LANES + j] + C[_CDT * LANES + j] >= W[_TQ * LANES + j]
                if not (quiet and (k & 31) == 0 and _settled(W, C, LC, j, trig[j])):
                    kk[j] = k + 1
                    continue
                st = _ST_FIXED  # no later sample can change a metric: as a fixed point
            # the trial ends at sample k
            code = 0
            m = k + 1
            if st == _ST_FIXED:
                m = ns[i] + 1
            elif st != _ST_END:
                code = int(st)
            dt = C[_CDT * LANES + j]
            res = out_m[i]
            pvel = W[_PVL * LANES + j]
            res[0] = W[_PF * LANES + j]
            res[1] = W[_IPF * LANES + j] * dt
            res[2] = pvel
            res[3] = W[_IPV * LANES + j] * dt
            res[4] = W[_PAC * LANES + j]
            res[5] = W[_IPA * LANES + j] * dt
            res[6] = W[_PDS * LANES + j]
            res[7] = W[_IPD * LANES + j] * dt
            res[8] = W[_IPD * LANES + j] * dt - W[_IPF * LANES + j] * dt
            res[9] = W[_XK * LANES + j]
            onset = np.nan
            if pvel > 0.0:
                thr = 0.05 * pvel
                for q in range(k + 1):
                    if abs(vbuf[j, q]) > thr:
                        onset = q * dt
                        break
            res[10] = onset
            res[11] = (m - 1) * dt - 0.0
            res[12] = m
            out_code[i] = code
            out_step[i] = k + 1 if code != 0 else -1
            out_ton[i] = ton[j] if trig[j] else np.nan
            if nxt < ntask:
                _lane_start(j, tasks[nxt], P, L, modes, fs_len, S, ns, W, C, LC, kk, trial, trig, ton, vbuf)
                nxt += 1
            else:
                trial[j] = -1
                W[_NN * LANES + j] = -1.0
                active -= 1


@_kernel()
def run_batch(P, L, modes, fs_flat, fs_off, fs_len, S, ns, out_m, out_code, out_step, out_ton):
    """Run many trials, keeping metrics only (one thread, ``LANES`` trials interleaved).

    Parameters
    ----------
    P, L, S : numpy.ndarray
        Per-trial packed parameters, laws and subject parameters (one row each).
    modes : numpy.ndarray
        Per-trial force source mode (0 trace, 1 subject).
    fs_flat, fs_off, fs_len : numpy.ndarray
        Concatenated force traces with each trial's offset and length.
    ns : numpy.ndarray
        Steps per trial.
    out_m, out_code, out_step, out_ton : numpy.ndarray
        Outputs: metrics rows, fault codes, fault steps, trigger times.

    Returns
    -------
    None
        Outputs are filled in place.
    """
    nmax = 0
    for i in range(ns.shape[0]):
        if ns[i] > nmax:
            nmax = ns[i]
    vbuf = np.empty((LANES, nmax + 1))
    tasks = np.arange(ns.shape[0])
    _run_lanes(tasks, P, L, modes, fs_flat, fs_off, fs_len, S, ns, vbuf, out_m, out_code, out_step, out_ton)


@_kernel(parallel=True)
def _run_batch_workers(nw, P, L, modes, fs_flat, fs_off, fs_len, S, ns, out_m, out_code, out_step, out_ton):
    ntr = ns.shape[0]
    nmax = 0
    for i in range(ntr):
        if ns[i] > nmax:
            nmax = ns[i]
    for w in prange(nw):
        tasks = np.arange(w, ntr, nw)
        vbuf = np.empty((LANES, nmax + 1))
        _run_lanes(tasks, P, L, modes, fs_flat, fs_off, fs_len, S, ns, vbuf, out_m, out_code, out_step, out_ton)


def run_batch_parallel(P, L, modes, fs_flat, fs_off, fs_len, S, ns, out_m, out_code, out_step, out_ton):
    """Multi-threaded :func:`run_batch`: one worker per numba thread
    (``numba.get_num_threads()``, i.e. all cores unless limited), trials dealt
    round-robin (a similar cost mix per worker), ``LANES`` interleaved in each.

    Parameters
    ----------
    P, L, modes, fs_flat, fs_off, fs_len, S, ns, out_m, out_code, out_step, out_ton
        As in :func:`run_batch`.

    Returns
    -------
    None
        Outputs are filled in place.
    """
    nw = max(1, min(get_num_threads(), ns.shape[0]))
    _run_batch_workers(nw, P, L, modes, fs_flat, fs_off, fs_len, S, ns, out_m, out_code, out_step, out_ton)
