"""Compiled (numba) step loop of the sampled power-assist model: the only code path of a run.

Packed inputs (built by :mod:`sim_backend.simulate`):

* ``pv`` rig parameters ``[dt, gain, servo_tau, mu, m2, g, v_eps, stroke,
  1/servo_tau, 1/v_eps, mu*m2*g]``
* ``lv`` mass law ``[kind, p0, p1, p2, threshold, 1/m1]``; kind 0 constant (p0 = m1),
  kind 1 exponential (p0 = final, p1 = amplitude, p2 = rate)
* ``sp`` virtual-subject parameters, see ``SUBJECT_FIELDS``
* ``out`` a ``(9, n + 1)`` array whose rows are ``SIGNALS``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import get_num_threads, njit, prange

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
    "run_trial",
    "trial_metrics_kernel",
    "run_batch",
    "run_batch_parallel",
]

SIGNALS = ("t", "force", "xd", "vd", "x", "v", "vc", "m1", "a")
SUBJECT_FIELDS = (
    "onset",  # s, start of the minimum-jerk reach
    "reach_duration",  # s
    "reach_distance",  # m
    "stiffness",  # N/m, hand impedance around the planned path
    "damping",  # N s/m
    "feedforward_mass",  # kg, inertia the feed-forward force is planned for
    "release_time",  # s, start of the release
    "release_ramp",  # s, the hand's force fades to 0 over this time (raised cosine)
)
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

# Flush-to-zero rule (DOMAIN.md "A numerical note"): after every step, a state whose
# magnitude is below FLUSH is set to exactly 0.0, so decaying states never enter the
# subnormal range (< 2.2e-308) where x86 arithmetic is ~10x slower. 1e-200 is far below
# any physically meaningful value, so no output changes within any tolerance.
FLUSH = 1e-200

# tanh from one exp (or expm1 near 0): within 2 ulp of libm's tanh (measured over
# |z| <= 22 and 1e-300 <= |z|), about 2x cheaper, and the hold phase of a trial, where
# |vd| ~ v_eps, spends most of its time here. |z| >= 22 gives exactly +-1 as libm does.
_TANH_SAT = 22.0


@njit(cache=True, inline="always")
def _tanh(z):
    az = abs(z)
    if az >= _TANH_SAT:
        t = 1.0
    elif az > 0.55:
        e = math.exp(-2.0 * az)
        t = (1.0 - e) / (1.0 + e)
    else:
        e = math.expm1(-2.0 * az)
        t = -e / (2.0 + e)
    return t if z >= 0.0 else -t


@njit(cache=True, inline="always")
def _flush(s):
    # Flush-to-zero rule, see FLUSH.
    if abs(s) < FLUSH:
        return 0.0
    return s


@njit(cache=True, inline="always")
def _m1_at(lv, t, triggered, t_on):
    if lv[0] == 0.0:
        return lv[1]
    if not triggered:
        return lv[1] + lv[2]
    return lv[1] + lv[2] * math.exp(-lv[3] * (t - t_on))


@njit(cache=True)
def controller_sample(pv, lv, k, f, xd, vd, x, triggered, t_on):
    """One controller sample (DOMAIN.md steps 2-4).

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
    dt = pv[0]
    t = k * dt
    vc = vd + pv[1] * (xd - x)  # Eq. 6, held over the step
    if lv[0] == 1.0 and not triggered and abs(vc) > lv[4]:
        triggered = True
        t_on = t
    m1a = _m1_at(lv, t, triggered, t_on)
    if lv[0] == 0.0:
        ia = lv[5]  # 1/m1, precomputed
        ib = ia
        ic = ia
    else:
        ia = 1.0 / m1a
        ib = 1.0 / _m1_at(lv, t + dt / 2, triggered, t_on)
        ic = 1.0 / _m1_at(lv, t + dt, triggered, t_on)
    r = pv[10]  # mu * m2 * g
    ive = pv[9]  # 1 / v_eps
    # classical RK4 on (xd, vd), f held; divisions by m1 and v_eps as products with
    # reciprocals (a rounding-level difference, and the same in every code path)
    k1x = vd
    k1v = (f - r * _tanh(vd * ive)) * ia
    y2 = vd + dt * k1v / 2
    k2x = y2
    k2v = (f - r * _tanh(y2 * ive)) * ib
    y3 = vd + dt * k2v / 2
    k3x = y3
    k3v = (f - r * _tanh(y3 * ive)) * ib
    y4 = vd + dt * k3v
    k4x = y4
    k4v = (f - r * _tanh(y4 * ive)) * ic
    xd1 = xd + dt * (k1x + 2 * k2x + 2 * k3x + k4x) / 6
    vd1 = vd + dt * (k1v + 2 * k2v + 2 * k3v + k4v) / 6
    return vc, m1a, _flush(xd1), _flush(vd1), triggered, t_on


@njit(cache=True)
def servo_advance(pv, x, v, vc):
    """One servo step (DOMAIN.md step 5): RK4 on (x, v) with vc held.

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
    dt = pv[0]
    itau = pv[8]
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
    x1 = x + dt * (k1x + 2 * k2x + 2 * k3x + k4x) / 6
    v1 = v + dt * (k1v + 2 * k2v + 2 * k3v + k4v) / 6
    return _flush(x1), _flush(v1)


@njit(cache=True)
def subject_force(t, x, v, sp):
    """Virtual operator's force at a sample (see :class:`sim_backend.VirtualSubject`).

    ``f = m_ff * a_p + K (x_p - x) + B (v_p - v)`` around a minimum-jerk plan
    ``x_p(t)`` of distance D over T from the onset, times a raised-cosine release
    weight from ``release_time`` over ``release_ramp``.

    Parameters
    ----------
    t : float
        Sample time, s.
    x, v : float
        Slider position (m) and velocity (m/s) at the sample.
    sp : numpy.ndarray
        Packed subject parameters, ``SUBJECT_FIELDS``.

    Returns
    -------
    float
        Load force, N.
    """
    onset = sp[0]
    T = sp[1]
    D = sp[2]
    s = (t - onset) / T
    if s <= 0.0:
        xp = 0.0
        vp = 0.0
        ap = 0.0
    elif s >= 1.0:
        xp = D
        vp = 0.0
        ap = 0.0
    else:
        s2 = s * s
        xp = D * s2 * s * (10.0 - 15.0 * s + 6.0 * s2)
        vp = D / T * s2 * (30.0 - 60.0 * s + 30.0 * s2)
        ap = D / (T * T) * s * (60.0 - 180.0 * s + 120.0 * s2)
    f = sp[5] * ap + sp[3] * (xp - x) + sp[4] * (vp - v)
    trel = sp[6]
    if t >= trel:
        ramp = sp[7]
        if ramp > 0.0 and t < trel + ramp:
            f *= 0.5 * (1.0 + math.cos(math.pi * (t - trel) / ramp))
        else:
            f = 0.0
    return f


# Status of one step (returned by _step): go on, or why the trial's loop ends there.
_ST_GO = 0
_ST_NONFINITE = 1  # = FAULT_NONFINITE
_ST_STROKE = 2  # = FAULT_STROKE
_ST_FIXED = 3  # exact fixed point reached: every later sample repeats this state
_ST_END = 4  # k == n: last sample written


@njit(cache=True, inline="always")
def _t_quiet(mode, nf, sp, dt):
    # time after which the source's force is exactly 0 for good
    if mode == 0:
        return nf * dt
    if sp[7] > 0.0:
        return sp[6] + sp[7]
    return sp[6]


@njit(cache=True, inline="always")
def _step(pv, lv, mode, fs, foff, nf, sp, k, n, t_quiet, xd, vd, x, v, triggered, t_on):
    # One step k of the model (DOMAIN.md steps 1-5): the only implementation, shared by
    # run_trial (all samples) and the batch kernels (metrics only). Returns the outputs
    # of sample k, the state at k + 1 and a status (_ST_*). The state at k + 1 is only
    # meaningful for _ST_GO and _ST_FIXED (then it equals the state at k).
    dt = pv[0]
    t = k * dt
    if mode == 0:
        f = fs[foff + k] if k < nf else 0.0
    else:
        f = subject_force(t, x, v, sp)
    at_rest = f == 0.0 and xd == 0.0 and vd == 0.0 and x == 0.0 and v == 0.0
    if at_rest and not triggered:
        # Exact shortcut: from rest with zero force every RK4 stage is exactly 0,
        # so the step maps 0 -> 0 (vc = 0, no trigger); skip the arithmetic.
        vc = 0.0
        m1k = _m1_at(lv, t, triggered, t_on)
        xd1 = 0.0
        vd1 = 0.0
    else:
        vc, m1k, xd1, vd1, triggered, t_on = controller_sample(pv, lv, k, f, xd, vd, x, triggered, t_on)
    a = (vc - v) * pv[8]
    x1 = x
    v1 = v
    if k >= n:
        status = _ST_END
    else:
        if at_rest and not triggered:
            x1 = 0.0
            v1 = 0.0
        else:
            x1, v1 = servo_advance(pv, x, v, vc)
        if not (math.isfinite(xd1) and math.isfinite(vd1) and math.isfinite(x1) and math.isfinite(v1)):
            status = _ST_NONFINITE
        elif abs(x1) > pv[7]:
            status = _ST_STROKE
        elif (
            f == 0.0
            and vd == 0.0
            and vd1 == 0.0
            and xd1 == xd
            and x1 == x
            and v1 == v
            and (k + 1) * dt >= t_quiet
        ):
            # Exact shortcut: a fixed point with vd = 0 and the force 0 for good; every
            # later step maps the state to itself (all RK4 stages of the controller are
            # 0 whatever m1 is, the servo map is time-invariant), so only t and m1 change.
            status = _ST_FIXED
        else:
            status = _ST_GO
    return f, vc, m1k, a, xd1, vd1, x1, v1, triggered, t_on, status


@njit(cache=True)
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
    t_quiet = _t_quiet(mode, nf, sp, dt)
    while True:
        f, vc, m1k, a, xd1, vd1, x1, v1, triggered, t_on, status = _step(
            pv, lv, mode, fs, 0, nf, sp, k, n, t_quiet, xd, vd, x, v, triggered, t_on
        )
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


@njit(cache=True)
def _argmax_abs(y, m):
    best = -1.0
    idx = 0
    for i in range(m):
        a = abs(y[i])
        if a > best:
            best = a
            idx = i
    return best, idx


@njit(cache=True)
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


@njit(cache=True, inline="always")
def _lane_start(j, i, P, L, modes, fs_len, S, ns, st_f, st_i, st_b):
    # st_f[j]: xd, vd, x, v, t_on, t_quiet, pf, pvel, pa, pd
    # st_i[j]: trial, k, i_f, i_v, i_a, i_d
    st_f[j, 0] = 0.0
    st_f[j, 1] = 0.0
    st_f[j, 2] = 0.0
    st_f[j, 3] = 0.0
    st_f[j, 4] = 0.0
    st_f[j, 5] = _t_quiet(modes[i], fs_len[i], S[i], P[i, 0])
    st_f[j, 6] = -1.0
    st_f[j, 7] = -1.0
    st_f[j, 8] = -1.0
    st_f[j, 9] = -1.0
    st_i[j, 0] = i
    st_i[j, 1] = 0
    st_i[j, 2] = 0
    st_i[j, 3] = 0
    st_i[j, 4] = 0
    st_i[j, 5] = 0
    st_b[j] = False


@njit(cache=True)
def _run_lanes(tasks, P, L, modes, fs_flat, fs_off, fs_len, S, ns, vbuf, out_m, out_code, out_step, out_ton):
    # Metrics-only run of the trials ``tasks`` with LANES of them in flight; peaks are
    # tracked on the fly exactly as trial_metrics_kernel finds them (first sample of the
    # largest |value|); only v is kept per sample (for the movement onset).
    ntask = tasks.shape[0]
    st_f = np.empty((LANES, 10))
    st_i = np.empty((LANES, 6), dtype=np.int64)
    st_b = np.zeros(LANES, dtype=np.bool_)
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
        for j in range(LANES):
            i = st_i[j, 0]
            if i < 0:
                continue
            k = st_i[j, 1]
            pv = P[i]
            x = st_f[j, 2]
            v = st_f[j, 3]
            f, vc, m1k, a, xd1, vd1, x1, v1, trig, t_on, status = _step(
                pv, L[i], modes[i], fs_flat, fs_off[i], fs_len[i], S[i], k, ns[i], st_f[j, 5],
                st_f[j, 0], st_f[j, 1], x, v, st_b[j], st_f[j, 4],
            )
            st_b[j] = trig
            st_f[j, 4] = t_on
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
            dt = pv[0]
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
            out_ton[i] = t_on if trig else np.nan
            if nxt < ntask:
                _lane_start(j, tasks[nxt], P, L, modes, fs_len, S, ns, st_f, st_i, st_b)
                nxt += 1
            else:
                st_i[j, 0] = -1
                active -= 1


@njit(cache=True)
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


@njit(cache=True, parallel=True)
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
