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
scalars. ``run_trial`` calls it per sample; the batch kernels (metrics only) run the
very same pieces stage by stage across ``LANES`` interleaved trials, and the public
per-step functions (``controller_sample``, ``servo_advance``, ``subject_force``,
``mass_sample``) unpack
the packed vectors and call the same pieces, so every path gives the same numbers
(bit-identical, tested).
"""

from __future__ import annotations

import math

import numpy as np
from numba import get_num_threads, njit, prange
from numba.core import types as _nbtypes
from numba.extending import intrinsic

from .operator_model import OPERATOR_FIELDS, _alpha, _operator_force


def _kernel(**options):
    # Every compiled function of the kernel: cached, and numpy's error model. Under it a
    # float division by zero gives inf/nan (which a run's non-finite check turns into a
    # fault; the parameters' validation rules it out anyway) instead of a zero test and a
    # ZeroDivisionError branch before every division, which costs ~2 % of the batch and
    # keeps LLVM from treating the arithmetic as straight-line code.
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
# arithmetic instead of calls to exp/expm1 made the batch ~25 % faster (A/B, same
# machine, interleaved): a call is a barrier across which every lane's live values are
# spilled, and the hold phase of a trial (|vd| ~ v_eps) evaluates four of these a step.
_TANH_SAT = 22.0
# Below 2**-55, tanh(z) = z - z**3/3 + ... rounds to z, and the rational branch gives
# exactly |z| (tested); the shortcut matters after the release, where vd decays through
# ~400 decades (down to the flush threshold) and ~90 % of those steps are in this range,
# and it keeps z * z there out of the subnormal range.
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
# path; ~3 % of the batch: a division's latency sits on each lane's dependency chain)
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


# Trials interleaved per batch worker: independent dependency chains in one loop, so
# the CPU overlaps one trial's exp/division latency with the others' work (each lane
# runs the very same scalar _step, so every lane's numbers are those of run_trial).
LANES = 4


@_kernel(inline="always")
def _lane_start(j, i, P, L, modes, fs_len, S, ns, st_f, st_i, st_b):
    # st_f[j]: xd, vd, x, v, t_on, t_quiet, pf, pvel, pa, pd, then the operator's
    # phase, percept, release time, percept weight, and the previous sample's m1
    # st_i[j]: trial, k, i_f, i_v, i_a, i_d
    dt = P[i, 0]
    st_f[j, 0] = 0.0
    st_f[j, 1] = 0.0
    st_f[j, 2] = 0.0
    st_f[j, 3] = 0.0
    st_f[j, 4] = 0.0
    st_f[j, 5] = _t_quiet(modes[i], fs_len[i], dt, math.inf, 0.0)
    st_f[j, 6] = -1.0
    st_f[j, 7] = -1.0
    st_f[j, 8] = -1.0
    st_f[j, 9] = -1.0
    st_f[j, 10] = 0.0
    st_f[j, 11] = -1.0
    st_f[j, 12] = math.inf
    st_f[j, 13] = _alpha(S[i, 9], dt) if modes[i] == 1 else 0.0
    st_f[j, 14] = _m1s(L[i, 0], L[i, 1], L[i, 2], L[i, 3], 0.0, False, 0.0)
    st_i[j, 0] = i
    st_i[j, 1] = 0
    st_i[j, 2] = 0
    st_i[j, 3] = 0
    st_i[j, 4] = 0
    st_i[j, 5] = 0
    st_b[j] = False


@_kernel()
def _run_lanes(tasks, P, L, modes, fs_flat, fs_off, fs_len, S, ns, vbuf, out_m, out_code, out_step, out_ton):
    # Metrics-only run of the trials ``tasks`` with LANES of them in flight, advanced
    # stage by stage across the lanes: the same scalar pieces as _step / _ctrl (so every
    # lane's numbers are run_trial's), but the lanes' independent tanh/exp and divisions
    # sit side by side, where the CPU overlaps their latency. Peaks are tracked on the
    # fly exactly as trial_metrics_kernel finds them (first sample of the largest |value|);
    # only v is kept per sample (for the movement onset).
    ntask = tasks.shape[0]
    st_f = np.empty((LANES, 15))
    st_i = np.empty((LANES, 6), dtype=np.int64)
    st_b = np.zeros(LANES, dtype=np.bool_)
    w_f = np.empty(LANES)
    w_vc = np.empty(LANES)
    w_ib = np.empty(LANES)
    w_ic = np.empty(LANES)
    w_k1 = np.empty(LANES)
    w_k2 = np.empty(LANES)
    w_k3 = np.empty(LANES)
    w_y2 = np.empty(LANES)
    w_y3 = np.empty(LANES)
    w_y4 = np.empty(LANES)
    w_xd1 = np.empty(LANES)
    w_vd1 = np.empty(LANES)
    w_rk = np.zeros(LANES, dtype=np.bool_)
    w_rest = np.zeros(LANES, dtype=np.bool_)
    nxt = 0
    active = 0
    for j in range(LANES):
        if nxt < ntask:
            _lane_start(j, tasks[nxt], P, L, modes, fs_len, S, ns, st_f, st_i, st_b)
            nxt += 1
            active += 1
        else:
            st_i[j, 0] = -1
    while active > 0:
        # steps 1-3 and the first RK4 stage
        for j in range(LANES):
            i = st_i[j, 0]
            if i < 0:
                continue
            k = st_i[j, 1]
            dt = P[i, 0]
            xd = st_f[j, 0]
            vd = st_f[j, 1]
            x = st_f[j, 2]
            v = st_f[j, 3]
            trig = st_b[j]
            mode = modes[i]
            ftr = fs_flat[fs_off[i] + k] if (mode == 0 and k < fs_len[i]) else 0.0
            f, s_op, p_op, trel = _source_force(
                mode, ftr, k * dt, dt, x, v, st_f[j, 14], st_f[j, 10], st_f[j, 11], st_f[j, 12], st_f[j, 13],
                S[i, 0], S[i, 1], S[i, 2], S[i, 3], S[i, 4], S[i, 5], S[i, 6], S[i, 7], S[i, 8], S[i, 10], S[i, 11],
            )  # fmt: skip
            st_f[j, 10] = s_op
            st_f[j, 11] = p_op
            st_f[j, 12] = trel
            if mode == 1:
                st_f[j, 5] = _t_quiet(mode, 0, dt, trel, S[i, 6])
            w_f[j] = f
            rest = f == 0.0 and xd == 0.0 and vd == 0.0 and x == 0.0 and v == 0.0 and not trig
            w_rest[j] = rest
            w_rk[j] = False
            if rest:
                # as in _step: from rest with zero force the step maps 0 -> 0
                w_vc[j] = 0.0
                w_xd1[j] = 0.0
                w_vd1[j] = 0.0
                continue
            vc, m1a, trig, t_on, trivial, ia, ib, ic = _ctrl_pre(
                dt, P[i, 1], L[i, 0], L[i, 1], L[i, 2], L[i, 3], L[i, 4], L[i, 5], k, f, xd, vd, x, trig, st_f[j, 4]
            )
            st_b[j] = trig
            st_f[j, 4] = t_on
            st_f[j, 14] = m1a
            w_vc[j] = vc
            if trivial:
                w_xd1[j] = _flush(xd)
                w_vd1[j] = 0.0
                continue
            w_rk[j] = True
            w_ib[j] = ib
            w_ic[j] = ic
            k1v = _ctrl_rate(f, P[i, 10], P[i, 9], vd, ia)
            w_k1[j] = k1v
            w_y2[j] = vd + dt * k1v / 2
        # RK4 stages 2 and 3
        for j in range(LANES):
            if w_rk[j]:
                i = st_i[j, 0]
                k2v = _ctrl_rate(w_f[j], P[i, 10], P[i, 9], w_y2[j], w_ib[j])
                w_k2[j] = k2v
                w_y3[j] = st_f[j, 1] + P[i, 0] * k2v / 2
        for j in range(LANES):
            if w_rk[j]:
                i = st_i[j, 0]
                k3v = _ctrl_rate(w_f[j], P[i, 10], P[i, 9], w_y3[j], w_ib[j])
                w_k3[j] = k3v
                w_y4[j] = st_f[j, 1] + P[i, 0] * k3v
        # RK4 stage 4 and the update of (xd, vd)
        for j in range(LANES):
            if w_rk[j]:
                i = st_i[j, 0]
                k4v = _ctrl_rate(w_f[j], P[i, 10], P[i, 9], w_y4[j], w_ic[j])
                xd1, vd1 = _ctrl_post(
                    P[i, 0], st_f[j, 0], st_f[j, 1], w_y2[j], w_y3[j], w_y4[j], w_k1[j], w_k2[j], w_k3[j], k4v
                )
                w_xd1[j] = xd1
                w_vd1[j] = vd1
        # step 5, checks, metrics
        for j in range(LANES):
            i = st_i[j, 0]
            if i < 0:
                continue
            k = st_i[j, 1]
            dt = P[i, 0]
            x = st_f[j, 2]
            v = st_f[j, 3]
            f = w_f[j]
            xd1 = w_xd1[j]
            vd1 = w_vd1[j]
            a, x1, v1, status = _step_post(
                dt,
                P[i, 8],
                P[i, 7],
                k,
                ns[i],
                st_f[j, 5],
                f,
                st_f[j, 0],
                st_f[j, 1],
                x,
                v,
                w_vc[j],
                xd1,
                vd1,
                w_rest[j],
            )
            vbuf[j, k] = v
            af = abs(f)
            if af > st_f[j, 6]:
                st_f[j, 6] = af
                st_i[j, 2] = k
            av = abs(v)
            if av > st_f[j, 7]:
                st_f[j, 7] = av
                st_i[j, 3] = k
            aa = abs(a)
            if aa > st_f[j, 8]:
                st_f[j, 8] = aa
                st_i[j, 4] = k
            ax = abs(x)
            if ax > st_f[j, 9]:
                st_f[j, 9] = ax
                st_i[j, 5] = k
            if status == _ST_GO:
                st_f[j, 0] = xd1
                st_f[j, 1] = vd1
                st_f[j, 2] = x1
                st_f[j, 3] = v1
                st_i[j, 1] = k + 1
                continue
            # the trial ends at sample k; after a fixed point the samples k+1..n repeat
            # sample k's x, v, a with f = 0, which changes no peak (first sample wins) and
            # no onset (|v| stays what it was at k)
            code = 0
            m = k + 1
            if status == _ST_FIXED:
                m = ns[i] + 1
            elif status != _ST_END:
                code = status
            res = out_m[i]
            pvel = st_f[j, 7]
            res[0] = st_f[j, 6]
            res[1] = st_i[j, 2] * dt
            res[2] = pvel
            res[3] = st_i[j, 3] * dt
            res[4] = st_f[j, 8]
            res[5] = st_i[j, 4] * dt
            res[6] = st_f[j, 9]
            res[7] = st_i[j, 5] * dt
            res[8] = st_i[j, 5] * dt - st_i[j, 2] * dt
            res[9] = x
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
            out_ton[i] = st_f[j, 4] if st_b[j] else np.nan
            if nxt < ntask:
                _lane_start(j, tasks[nxt], P, L, modes, fs_len, S, ns, st_f, st_i, st_b)
                nxt += 1
            else:
                st_i[j, 0] = -1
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
