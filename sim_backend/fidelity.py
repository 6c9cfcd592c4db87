"""Stimulus fidelity of one trial: the dynamics the rig rendered, identified from its stored samples.

The controller commands an object of inertia m1 resisted by μ·m2·g (docs/model.md); what
the subject feels is the measured force against the measured motion. This module
identifies that rendered dynamics by least squares, the latency of the slider behind the
servo model, the velocity tracking error and the loop's late samples, compares them with
what the protocol commanded and says which figures pass their thresholds
(docs/rig.md, "Stimulus fidelity"). Pure numpy; nothing here touches a database or a rig.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .params import AssistParams, ConstantMass, ExponentialMass, MassLaw
from .results import SimResult

__all__ = ["FidelityThresholds", "Fidelity", "estimate_fidelity", "NOT_ENOUGH_MOTION", "NOT_IDENTIFIABLE", "UNFLAGGED"]

#: The reason given when a trial has too little movement to identify its dynamics
#: (a motionless or very short trial): the figures are None and the trial is not flagged.
NOT_ENOUGH_MOTION = "not enough motion to identify"
#: The reason given when the trial moved but its push did not excite the inertia apart
#: from the resistance (e.g. a trial that ends while the slider still speeds up): the
#: identified figures are None and the trial is not flagged (docs/rig.md).
NOT_IDENTIFIABLE = "too little excitation to identify the rendered mass"
#: Reasons that do not flag a trial.
UNFLAGGED = (NOT_ENOUGH_MOTION, NOT_IDENTIFIABLE)

# Rows enter the fit when the slider moves faster than this many v_eps over the whole
# of the row's filter window: there the tanh resistance is saturated (tanh(5) = 0.9999),
# so it acts as a constant force, and the slider's creep at the start of a push (where
# tanh(v/v_eps) and tanh(vd/v_eps) differ by up to 1) stays out of the fit.
# The inertia is identifiable when at least this share of each mass column's energy is
# its own (1 / VIF, `_unique_share`): below it the column is nearly the resistance's (a
# push that only speeds up), and the estimate takes up the slider's tracking error.
_MIN_UNIQUE_SHARE = 0.5
_MOVING_V_EPS = 5.0
# Less movement than this (s), or a peak speed below this, and the inertia cannot be
# told from the resistance.
_MIN_MOVING_S = 0.1
_MIN_PEAK_SPEED = 0.01  # m/s
# The fit listens to the band of a voluntary push: force and regressors are summed over
# blocks of _BLOCK_S, then averaged twice over _BLOCKS blocks (a triangle of ~0.24 s,
# −3 dB near 3.6 Hz); one row per block.
_BLOCK_S = 0.011
_BLOCKS = 11
# The latency is searched over this range of lags, s (negative: the slider leads the
# servo model, which only a mis-set servo_tau or a wrong sign can do).
_LAG_MIN_S = -0.02
_LAG_MAX_S = 0.2
# The exponential's apparent rate is searched within this factor of the commanded rate.
_RATE_SPAN = 4.0
_RATE_TOL = 0.01  # in log(rate): the rate to 0.5 %


@dataclass(frozen=True)
class FidelityThresholds:
    """Limits past which a trial's rendered stimulus is flagged (docs/rig.md, "Stimulus fidelity").

    Parameters
    ----------
    m1_rel : float, default 0.10
        Largest relative error of the apparent inertia (and of an exponential law's
        apparent amplitude), |apparent − commanded| / commanded: the Weber fraction
        of lifted weight.
    friction_rel : float, default 0.20
        Largest relative error of the apparent resistance.
    latency_ms : float, default 20.0
        Largest latency of the slider behind the servo model, ms (below the ~25 ms
        that raise perceived mass by one JND).
    tracking_rms : float, default 0.01
        Largest RMS of commanded − measured velocity over the trial, m/s.
    late_samples : int, default 20
        Most late or missed samples in a trial.
    force_gain_rel : float, default 0.10
        Largest error of the force sensor's gain, |gain − 1|, from the force calibration
        with a reference weight (`sim_backend.force_calibration`; a trial's own signals
        cannot show it): the subject feels m1 / gain, so 10 % is one JND.
    """

    m1_rel: float = 0.10
    friction_rel: float = 0.20
    latency_ms: float = 20.0
    tracking_rms: float = 0.01
    late_samples: int = 20
    force_gain_rel: float = 0.10

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> FidelityThresholds:
        """Build thresholds from a mapping (a protocol's ``fidelity_thresholds``); missing keys keep their defaults.

        Parameters
        ----------
        data : mapping or None
            Field name to value.

        Returns
        -------
        FidelityThresholds
            The thresholds.

        Raises
        ------
        ValueError
            For an unknown key or a value that is not a positive number, naming the field.
        """
        out: dict[str, Any] = {}
        for key, value in (data or {}).items():
            if key not in cls.__dataclass_fields__:
                raise ValueError(f"{key}: not a fidelity threshold")
            if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
                raise ValueError(f"{key}: must be a number > 0")
            out[key] = int(value) if key == "late_samples" else float(value)
        return cls(**out)

    def to_dict(self) -> dict[str, float]:
        """Return the thresholds as a JSON-friendly dict.

        Returns
        -------
        dict
            Field name to value.
        """
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass(frozen=True)
class Fidelity:
    """What the rig rendered in one trial, against what the protocol commanded.

    Parameters
    ----------
    apparent_m1_kg : float or None
        Identified inertia (for an exponential law: its final value), kg.
    apparent_friction_n : float or None
        Identified resistance while the slider moves, N.
    apparent_amplitude_kg, apparent_rate_per_s : float or None
        Identified amplitude (kg) and rate (1/s) of an exponential law's decay; None for
        a constant law or an exponential one that never triggered.
    commanded_m1_kg, commanded_friction_n : float or None
        What the controller was told to render: m1 (an exponential law's final value,
        or final + amplitude if it never triggered) and μ·m2·g.
    latency_ms : float or None
        How much later the measured velocity follows the commanded one than the servo
        model (first order, servo_tau) says it should, ms.
    tracking_rms : float or None
        RMS of commanded − measured velocity over the trial, m/s.
    late_samples : int or None
        Late or missed samples counted by the loop (None: no counts given).
    identifiable : bool
        Whether the trial's motion identifies the rendered dynamics (False: the
        identified figures are None, the reason says why, and they do not flag).
    flagged : bool
        Whether a figure passed its threshold.
    reasons : tuple of str
        One sentence per figure past its threshold, or `NOT_ENOUGH_MOTION` or
        `NOT_IDENTIFIABLE` (which do not flag).
    """

    apparent_m1_kg: float | None
    apparent_friction_n: float | None
    apparent_amplitude_kg: float | None
    apparent_rate_per_s: float | None
    commanded_m1_kg: float | None
    commanded_friction_n: float | None
    latency_ms: float | None
    tracking_rms: float | None
    late_samples: int | None
    identifiable: bool
    flagged: bool
    reasons: tuple[str, ...]

    def to_dict(self) -> dict[str, Any]:
        """Return the figures as a JSON-safe dict (no NaN or inf: those become None).

        Returns
        -------
        dict
            ``apparent_m1_kg, apparent_friction_n, apparent_amplitude_kg,
            apparent_rate_per_s, commanded_m1_kg, commanded_friction_n, latency_ms,
            tracking_rms, late_samples, identifiable, flagged, reasons`` (reasons a list).
        """
        out: dict[str, Any] = {}
        for key in self.__dataclass_fields__:
            value = getattr(self, key)
            if key == "reasons":
                out[key] = list(value)
            elif key in ("flagged", "identifiable"):
                out[key] = bool(value)
            elif key == "late_samples":
                out[key] = None if value is None else int(value)
            else:
                out[key] = _finite(value)
        return out


def _finite(value: float | None) -> float | None:
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


class _Band:
    """The linear filter and decimation of the fit (`_BLOCK_S`, `_BLOCKS`).

    The same linear operator on the force and on every regressor column keeps the
    model's linear relation exact, so it only chooses the band the fit listens to (and
    makes each evaluation of the rate search cheap: one row per block).
    """

    def __init__(self, n: int, dt: float):
        self.block = max(1, int(round(_BLOCK_S / dt)))
        self.blocks = n // self.block
        self.rows = self.blocks - 2 * (_BLOCKS - 1)

    def moving(self, v: np.ndarray, speed: float) -> np.ndarray:
        """Rows whose whole filter window moves faster than ``speed`` (in one direction)."""
        if self.rows <= 0:
            return np.zeros(0, dtype=bool)
        m = self.blocks * self.block
        slow = np.abs(v[:m]).reshape(self.blocks, self.block).min(axis=1) <= speed
        # slow blocks in each row's window (2·_BLOCKS − 1 blocks), by a cumulative sum
        count = np.concatenate([[0], np.cumsum(slow)])
        return count[2 * _BLOCKS - 1 :] == count[: self.rows]

    def __call__(self, X: np.ndarray) -> np.ndarray:
        """Filter the signals X (samples along the last axis); rows along the last axis."""
        m = self.blocks * self.block
        B = X[..., :m].reshape(X.shape[:-1] + (self.blocks, self.block)).sum(axis=-1)
        for _ in range(2):
            c = np.zeros(B.shape[:-1] + (B.shape[-1] + 1,))
            np.cumsum(B, axis=-1, out=c[..., 1:])
            B = c[..., _BLOCKS:] - c[..., :-_BLOCKS]
        return B * (1.0 / (self.block * _BLOCKS * _BLOCKS))


def _solve3(G: np.ndarray, b: np.ndarray) -> tuple[float, float, float] | None:
    """Solve a symmetric 3×3 system by its adjugate (the rate search calls it often)."""
    (a, d, e), (_, b2, f), (_, _, c) = G.tolist()
    A, B, C = b2 * c - f * f, a * c - e * e, a * b2 - d * d
    D, E, F = e * f - d * c, d * f - b2 * e, d * e - a * f
    det = a * A + d * D + e * E
    if not det > 0:
        return None
    y0, y1, y2 = b.tolist()
    return ((A * y0 + D * y1 + E * y2) / det, (D * y0 + B * y1 + F * y2) / det, (E * y0 + F * y1 + C * y2) / det)


def _solve(G: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """Normal equations G·x = b, scaled to unit diagonal; None if (nearly) singular."""
    d = np.diag(G)
    if not np.all(d > 0):
        return None
    s = np.sqrt(d)
    Gs = G / np.outer(s, s)
    if np.linalg.cond(Gs) > 1e8:
        return None
    try:
        return np.linalg.solve(Gs, b / s) / s
    except np.linalg.LinAlgError:
        return None


def _unique_share(G: np.ndarray, masses: int) -> float:
    """Least share of a mass column's energy that the other columns cannot explain (1 / VIF).

    G is the fit's Gram matrix; its first ``masses`` columns carry the inertia (m1, or
    an exponential law's final value and amplitude). A share near 0: that column is
    nearly a combination of the others, and its estimate takes up any model error.
    """
    try:
        inv = np.linalg.inv(G)
    except np.linalg.LinAlgError:
        return 0.0
    shares = [1.0 / (G[i, i] * inv[i, i]) for i in range(masses)]
    return float(min(shares)) if all(math.isfinite(x) for x in shares) else 0.0


def _min_samples(params: AssistParams) -> int:
    """Shortest trial with figures: the filter's two edges plus `_MIN_MOVING_S`."""
    block = max(1, int(round(_BLOCK_S / params.dt)))
    return (2 * (_BLOCKS - 1) + 1) * block + int(math.ceil(_MIN_MOVING_S / params.dt))


def _trigger_time(result: SimResult, law: ExponentialMass) -> float | None:
    """The exponential law's t_on: the first sample whose |vc| exceeds the threshold (docs/model.md)."""
    vc = result.vc
    if np.all(np.isfinite(vc)):
        hit = np.flatnonzero(np.abs(vc) > law.threshold)
        return float(result.t[hit[0]]) if hit.size else None
    return result.t_on


def _identify(
    result: SimResult, params: AssistParams, law: MassLaw
) -> tuple[float, float, float | None, float | None, float] | None:
    """(m1 or final, resistance, amplitude, rate, unique share) fitted to force = m1(t)·a + c·tanh(v/v_eps).

    a is the central difference of the measured velocity; force and regressors are
    filtered alike (`_Band`, the band of a voluntary push) and the fit uses the rows
    whose filter window moves throughout. The unique share (`_unique_share`) says how
    well the inertia is told from the resistance.
    """
    f, v = result.force, result.v
    if f.size < _min_samples(params) or not (np.all(np.isfinite(f)) and np.all(np.isfinite(v))):
        return None
    if not np.max(np.abs(v)) >= _MIN_PEAK_SPEED:
        return None
    band = _Band(f.size, params.dt)
    rows = band.moving(v, _MOVING_V_EPS * params.v_eps)
    if np.count_nonzero(rows) * band.block * params.dt < _MIN_MOVING_S:
        return None
    a = np.gradient(v, params.dt)
    # tanh(x) = 1 − 2/(e^{2x} + 1): a third of np.tanh's cost, exact to rounding
    resist = 1.0 - 2.0 / (np.exp(2.0 / params.v_eps * v) + 1.0)
    base = band(np.stack([a, resist, f]))[:, rows]
    G2 = base @ base.T  # [a, r, f] x [a, r, f]
    t_on = _trigger_time(result, law) if isinstance(law, ExponentialMass) else None
    if t_on is None or law.amplitude == 0.0 or law.rate == 0.0:
        sol = _solve(G2[:2, :2], G2[:2, 2])
        if sol is None:
            return None
        return float(sol[0]), float(sol[1]), None, None, _unique_share(G2[:2, :2], 1)
    t = result.t
    on = int(np.searchsorted(t, t_on, side="right"))  # before t_on the decay factor is 1
    since_on, a_on = t[on:] - t_on, a[on:]

    def fit_at(log_rate: float) -> tuple[np.ndarray, np.ndarray, float] | None:
        # variable projection: at a given rate the model is linear in (final,
        # amplitude, resistance); only the decay column changes with the rate
        col = a.copy()
        col[on:] = a_on * np.exp(-math.exp(log_rate) * since_on)
        col = band(col)[rows]
        cb = base @ col
        G = np.array([[G2[0, 0], cb[0], G2[0, 1]], [cb[0], col @ col, cb[1]], [G2[0, 1], cb[1], G2[1, 1]]])
        b = np.array([G2[0, 2], cb[2], G2[1, 2]])
        sol = _solve3(G, b)
        if sol is None:
            return None
        x = np.asarray(sol)
        return G, b, float(G2[2, 2] - 2.0 * x @ b + x @ G @ x)

    def cost(log_rate: float) -> float:
        fit = fit_at(log_rate)
        return math.inf if fit is None else fit[2]

    # Brent's bounded search of the rate on a log scale. scipy.optimize is imported
    # here, not at the top: `import sim_backend` (every trial process) would pay for it.
    from scipy.optimize import minimize_scalar  # noqa: PLC0415

    lo, hi = math.log(law.rate / _RATE_SPAN), math.log(law.rate * _RATE_SPAN)
    found = minimize_scalar(cost, bounds=(lo, hi), method="bounded", options={"xatol": _RATE_TOL / 2})
    best = float(found.x)
    fit = fit_at(best)
    sol = None if fit is None else _solve(fit[0], fit[1])
    if sol is None:
        return None
    final, amplitude, c = sol
    return float(final), float(c), float(amplitude), math.exp(best), _unique_share(fit[0], 2)


def _fft_size(n: int) -> int:
    """Smallest 2^a·3^b·5^c ≥ n (sizes numpy's FFT handles fastest)."""
    best = 1 << max(0, (n - 1).bit_length())
    p5 = 1
    while p5 < best:
        p35 = p5
        while p35 < best:
            m = p35
            while m < n:
                m *= 2
            best = min(best, m)
            p35 *= 3
        p5 *= 5
    return best


@functools.lru_cache(maxsize=8)
def _powers(P: float, m: int) -> np.ndarray:
    """P^0 .. P^m (read-only: cached across trials of the same rig)."""
    out = np.exp(np.arange(m + 1) * math.log(P))
    out.flags.writeable = False
    return out


def _servo_model(vc: np.ndarray, params: AssistParams) -> np.ndarray:
    """Velocity the servo model gives for the held commands vc, from rest (docs/model.md, step 5).

    The model's RK4 step of dv/dt = (vc − v)/servo_tau is exactly
    v_{k+1} = P·v_k + (1 − P)·vc_k with P the degree-4 Taylor polynomial of e^{−dt/τ};
    the recursion is summed in closed form, in blocks short enough for P^−j to stay finite.
    """
    h = params.dt / params.servo_tau
    P = 1.0 - h + h * h / 2.0 - h**3 / 6.0 + h**4 / 24.0
    n = vc.size
    out = np.zeros(n)
    if not 0.0 < P < 1.0:  # outside the stable region: a one-sample delay
        out[1:] = vc[:-1]
        return out
    block = max(1, int(300.0 / -math.log(P)))
    all_powers = _powers(P, min(block, n))
    state = 0.0  # v at the first sample of the block
    for k0 in range(0, n, block):
        u = vc[k0 : k0 + block]
        m = u.size
        powers = all_powers[: m + 1]
        # v_{k0+j} = P^j·state + (1 − P)·Σ_{i<j} P^{j−1−i}·u_i
        acc = np.concatenate([[0.0], np.cumsum(u / powers[1:])])  # Σ_{i<j} P^{−(i+1)} u_i
        seg = powers[: m + 1] * (state + (1.0 - P) * acc)
        out[k0 : k0 + m] = seg[:m]
        state = seg[m]
    return out


def _latency_s(result: SimResult, params: AssistParams) -> float | None:
    """Delay of the measured velocity behind the servo model's response to the commands, s.

    Cross-correlation (by FFT) of the servo model's velocity with the measured one; the
    peak is refined between samples by a parabola through it and its neighbours.
    """
    vc, v = result.vc, result.v
    n = vc.size
    if n < _min_samples(params) or not (np.all(np.isfinite(vc)) and np.all(np.isfinite(v))):
        return None
    if not np.max(np.abs(v)) >= _MIN_PEAK_SPEED:
        return None
    dt = params.dt
    lag_lo = max(int(math.floor(_LAG_MIN_S / dt)), -(n - 1))
    lag_hi = min(int(math.ceil(_LAG_MAX_S / dt)), n - 1)
    # circular correlation without wrap-around for lags in [lag_lo, lag_hi]
    nfft = _fft_size(n + max(lag_hi, -lag_lo) + 1)
    model = _servo_model(vc, params)
    xc = np.fft.irfft(np.conj(np.fft.rfft(model, nfft)) * np.fft.rfft(v, nfft), nfft)
    lags = np.arange(lag_lo, lag_hi + 1)
    vals = xc[lags % nfft]
    i = int(np.argmax(vals))
    if not vals[i] > 0:
        return None
    shift = 0.0
    if 0 < i < lags.size - 1:
        y0, y1, y2 = vals[i - 1], vals[i], vals[i + 1]
        den = y0 - 2.0 * y1 + y2
        if den < 0:
            shift = 0.5 * (y0 - y2) / den
    return float((lags[i] + shift) * dt)


def _late_samples(loop_counts: Mapping[str, Any] | None) -> int | None:
    """Deadline misses of the loop (a sample that did not arrive, or a command sent after the next tick)."""
    if not loop_counts:
        return None
    for key in ("misses", "sample_timeouts", "timeouts"):
        value = loop_counts.get(key)
        if isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value):
            return int(value)
    return None


def _commanded_m1(law: MassLaw, triggered: bool) -> float:
    if isinstance(law, ConstantMass):
        return float(law.m1)
    return float(law.final if triggered else law.final + law.amplitude)


def _rel_reason(name: str, apparent: float, commanded: float, unit: str, limit: float) -> str | None:
    if not commanded > 0:
        return None
    rel = (apparent - commanded) / commanded
    if abs(rel) <= limit:
        return None
    side = "above" if rel > 0 else "below"
    return (
        f"{name} {apparent:.2f} {unit} is {abs(rel) * 100:.0f} % {side} the commanded "
        f"{commanded:.2f} {unit} (limit {limit * 100:.0f} %)"
    )


def estimate_fidelity(
    result: SimResult,
    params: AssistParams,
    law: MassLaw,
    *,
    loop_counts: Mapping[str, int] | None = None,
    thresholds: FidelityThresholds = FidelityThresholds(),
) -> Fidelity:
    """Identify what the rig rendered in one trial and compare it with what was commanded.

    Parameters
    ----------
    result : SimResult
        The trial's samples (a simulation or a rig recording; a faulted trial's samples
        up to its fault).
    params : AssistParams
        The trial's parameters (m2, μ, g, v_eps, servo_tau, dt).
    law : ConstantMass or ExponentialMass
        The trial's mass law.
    loop_counts : mapping, optional
        The loop's own counts (``TimingStats.to_dict()``, optionally merged with the
        link counters): ``misses`` is taken as the late samples (else
        ``sample_timeouts`` or ``timeouts``). None: late_samples is None.
    thresholds : FidelityThresholds, optional
        Limits past which the trial is flagged.

    Returns
    -------
    Fidelity
        The figures, whether the trial is flagged and why. A trial with too little
        movement gets None figures and the reason `NOT_ENOUGH_MOTION`, one whose push
        does not tell the inertia from the resistance None figures and
        `NOT_IDENTIFIABLE`; both unflagged.
        Never raises for a stored trial's samples.
    """
    fit = latency = tracking = None
    if len(result) >= _min_samples(params):  # a shorter trial is all start-up transient
        with np.errstate(all="ignore"):
            fit = _identify(result, params, law)
            latency = _latency_s(result, params)
            diff = result.vc - result.v
            diff = diff[np.isfinite(diff)]
            tracking = float(np.sqrt(np.mean(diff * diff))) if diff.size else None
    late = _late_samples(loop_counts)
    triggered = isinstance(law, ExponentialMass) and _trigger_time(result, law) is not None
    commanded_m1 = _commanded_m1(law, triggered)
    commanded_c = float(params.resistance)
    reasons: list[str] = []
    m1 = c = amplitude = rate = None
    identifiable = fit is not None and fit[4] >= _MIN_UNIQUE_SHARE
    if fit is None:
        reasons.append(NOT_ENOUGH_MOTION)
    elif not identifiable:
        reasons.append(NOT_IDENTIFIABLE)
    else:
        m1, c, amplitude, rate = (_finite(x) for x in fit[:4])
        for name, apparent, commanded, unit, limit in (
            ("apparent m1", m1, commanded_m1, "kg", thresholds.m1_rel),
            ("apparent amplitude", amplitude, float(getattr(law, "amplitude", 0.0)), "kg", thresholds.m1_rel),
            ("apparent resistance", c, commanded_c, "N", thresholds.friction_rel),
        ):
            if apparent is not None:
                why = _rel_reason(name, apparent, commanded, unit, limit)
                if why:
                    reasons.append(why)
    latency_ms = None if latency is None else _finite(latency * 1e3)
    if latency_ms is not None and latency_ms > thresholds.latency_ms:
        reasons.append(f"latency {latency_ms:.1f} ms is over the limit of {thresholds.latency_ms:g} ms")
    tracking = _finite(tracking)
    if tracking is not None and tracking > thresholds.tracking_rms:
        reasons.append(
            f"velocity tracking error {tracking * 1e3:.1f} mm/s RMS is over the limit of "
            f"{thresholds.tracking_rms * 1e3:g} mm/s"
        )
    if late is not None and late > thresholds.late_samples:
        reasons.append(f"{late} late or missed samples, over the limit of {thresholds.late_samples}")
    flagged = any(r not in UNFLAGGED for r in reasons)
    return Fidelity(
        apparent_m1_kg=m1,
        apparent_friction_n=c,
        apparent_amplitude_kg=amplitude,
        apparent_rate_per_s=rate,
        commanded_m1_kg=commanded_m1,
        commanded_friction_n=commanded_c,
        latency_ms=latency_ms,
        tracking_rms=tracking,
        late_samples=late,
        identifiable=identifiable,
        flagged=flagged,
        reasons=tuple(reasons),
    )
