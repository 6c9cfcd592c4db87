"""Order (interval) bias of two-interval weight comparisons: the PSE shift between comparison-first and -second trials."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import optimize, special, stats

from .psychometric import fit_psychometric, pool_trials

__all__ = ["OrderBias", "order_bias", "comparison_heavier"]

_LN3 = float(np.log(3.0))
_Z75 = float(special.ndtri(0.75))
_P_EPS = 1e-12


def comparison_heavier(intervals: Sequence[int], answers: Sequence[str]) -> np.ndarray:
    """Whether each two-interval answer says the comparison felt heavier.

    Parameters
    ----------
    intervals : sequence of {1, 2}
        The lift that rendered the comparison in each trial.
    answers : sequence of {"first", "second"}
        The lift that felt heavier.

    Returns
    -------
    ndarray of bool

    Examples
    --------
    >>> comparison_heavier([1, 2, 2], ["first", "first", "second"]).tolist()
    [True, False, True]
    """
    iv = np.asarray(intervals)
    if iv.ndim != 1 or not np.isin(iv, (1, 2)).all():
        raise ValueError("intervals must be 1 or 2 (the lift that rendered the comparison)")
    ans = list(answers)
    if len(ans) != iv.size:
        raise ValueError(f"intervals and answers must have equal length; got {iv.size} and {len(ans)}")
    if any(a not in ("first", "second") for a in ans):
        raise ValueError("answers must be 'first' or 'second' (the lift that felt heavier)")
    return np.array([(a == "second") == (i == 2) for a, i in zip(ans, iv)], dtype=bool)


@dataclass(frozen=True)
class OrderBias:
    """Order bias of a two-interval task, from one psychometric function per comparison position.

    The model: ``P(comparison heavier) = lapse + (1 − 2 lapse) F((x − pse + s bias) / jnd)``
    with ``s = +1`` when the comparison is the second lift and ``−1`` when it is the
    first, so the comparison-first PSE is ``pse + bias`` and the comparison-second PSE
    ``pse − bias``: both positions share the slope and the lapse rate.

    Attributes
    ----------
    status : {"ok", "one_interval", "flat", "separated", "not_converged", "extrapolated"}
        ``"ok"``: fitted. ``"one_interval"``: every trial had the comparison in the same
        lift, so no bias can be told from the PSE. ``"flat"``, ``"separated"``,
        ``"not_converged"``, ``"extrapolated"`` (PSE unlocated): the pooled function
        (:func:`fit_psychometric` over all trials) has no slope to measure a shift
        against, or the joint fit steps from all one answer to the other at each
        position (``"separated"``) or does not settle; no estimates then.
    bias_kg : float or None
        ``(pse_first − pse_second) / 2`` in the level's units. Positive: the second
        lift feels heavier (a comparison in it is judged heavier at a lower level).
    bias_ci : tuple or None
        Profile-likelihood interval of ``bias_kg`` (chi-square, 1 df); a side is None
        where the profile does not fall below the cut within ± the level range.
    bias_jnd : float or None
        ``bias_kg / jnd``: the bias in JNDs (the virtual observer's ``order_bias``). The
        fitted JND of a single adaptive run (some 50 trials) is unsteady; compare runs
        by ``bias_kg`` there.
    pse, pse_first, pse_second, jnd, lapse : float or None
        The joint fit: the order-free PSE (midway), each position's PSE, the shared
        JND (75 % point minus 50 % point of F) and lapse rate.
    p_first : float
        Proportion of answers "first"; about 0.5 without a bias when the comparison is
        first in half the trials at matched levels (descriptive).
    p_first_ci : tuple of float
        Wilson interval of ``p_first``.
    n_trials, n_comparison_first, n_comparison_second : int
    model : str
    ci : float
    log_likelihood : float or None
    notes : list of str
    """

    status: str
    bias_kg: float | None
    bias_ci: tuple[float | None, float | None] | None
    bias_jnd: float | None
    pse: float | None
    pse_first: float | None
    pse_second: float | None
    jnd: float | None
    lapse: float | None
    p_first: float
    p_first_ci: tuple[float, float]
    n_trials: int
    n_comparison_first: int
    n_comparison_second: int
    model: str
    ci: float
    log_likelihood: float | None
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        """JSON-able summary.

        Returns
        -------
        dict
        """
        out = {k: getattr(self, k) for k in self.__dataclass_fields__}
        for key in ("bias_ci", "p_first_ci"):
            if out[key] is not None:
                out[key] = list(out[key])
        return out


def _wilson(k: int, n: int, ci: float) -> tuple[float, float]:
    z = float(special.ndtri(0.5 + ci / 2.0))
    p = k / n
    den = 1.0 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return float(max(mid - half, 0.0)), float(min(mid + half, 1.0))


class _Joint:
    """Binomial likelihood of the shared-slope model over distinct (level, position) cells."""

    def __init__(self, x, s, k, n, model, lo, hi):
        self.x, self.s, self.k, self.n = x, s, k, n
        self.q = _LN3 if model == "logistic" else _Z75
        self.logistic = model == "logistic"
        self.lo, self.hi = lo, hi

    def _parts(self, theta: np.ndarray):
        pse, nu, bias, lam = theta
        scale = self.q * np.exp(-nu)
        z = scale * (self.x - pse + self.s * bias)
        if self.logistic:
            F = special.expit(z)
            f = F * (1.0 - F)
        else:
            F = special.ndtr(z)
            f = np.exp(-0.5 * z * z) / np.sqrt(2.0 * np.pi)
        P = np.clip(lam + (1.0 - 2.0 * lam) * F, _P_EPS, 1.0 - _P_EPS)
        return scale, z, F, f, P

    def loglik(self, theta: np.ndarray) -> float:
        P = self._parts(theta)[4]
        return float((special.xlogy(self.k, P) + special.xlogy(self.n - self.k, 1.0 - P)).sum())

    def score_information(self, theta: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """Log likelihood, score and expected (Fisher) information at ``theta``."""
        scale, z, F, f, P = self._parts(theta)
        lam = theta[3]
        ll = float((special.xlogy(self.k, P) + special.xlogy(self.n - self.k, 1.0 - P)).sum())
        a = (1.0 - 2.0 * lam) * f
        dP = np.stack([-a * scale, -a * z, a * scale * self.s, 1.0 - 2.0 * F])  # (4, cells)
        r = self.k / P - (self.n - self.k) / (1.0 - P)
        w = self.n / (P * (1.0 - P))
        return ll, dP @ r, (dP * w) @ dP.T

    def maximize(self, start: np.ndarray, fixed_bias: float | None = None) -> tuple[np.ndarray, float, bool]:
        """Maximum over theta (``bias`` held at ``fixed_bias`` if given): Fisher scoring in the box.

        Levenberg-Marquardt damping; a coordinate on a bound whose score points outward
        is held there for the step.
        """
        lo, hi = self.lo, self.hi
        theta = np.clip(np.array(start, dtype=float), lo, hi)
        free = np.ones(4, dtype=bool)
        if fixed_bias is not None:
            theta[2] = fixed_bias
            free[2] = False
        span = np.where(hi > lo, hi - lo, 1.0)
        tau = 1e-3
        ll = self.loglik(theta)
        for _ in range(300):
            ll, g, info = self.score_information(theta)
            hold = ~free | ((theta <= lo) & (g < 0)) | ((theta >= hi) & (g > 0))
            g = np.where(hold, 0.0, g)
            if np.abs(g * span).max() < 1e-9:
                return theta, ll, True
            info = np.where(hold[:, None] | hold[None, :], 0.0, info) + np.diag(hold * 1.0)
            diag = np.diag(info).copy()
            for _try in range(12):
                step = np.linalg.solve(info + np.diag(tau * diag + 1e-12), g)
                cand = np.clip(theta + step, lo, hi)
                if not free[2]:
                    cand[2] = theta[2]
                cand_ll = self.loglik(cand)
                if cand_ll >= ll:
                    break
                tau *= 10.0
            else:
                return theta, ll, True  # no ascent step left: a numerical maximum
            tau = max(tau / 10.0, 1e-9)
            moved = np.abs(cand - theta).max() / span.max()
            theta, gain, ll = cand, cand_ll - ll, cand_ll
            if moved < 1e-12 and gain < 1e-12:
                return theta, ll, True
        return theta, ll, False


def order_bias(
    levels: Sequence[float],
    intervals: Sequence[int],
    answers: Sequence[str] | Sequence[bool],
    *,
    model: str = "cumnormal",
    ci: float = 0.95,
    lapse_max: float = 0.1,
) -> OrderBias:
    """Estimate the order (interval) bias of two-interval comparisons.

    Fits one psychometric function per comparison position (first or second lift)
    with a shared JND and lapse rate, by maximum likelihood, and reports half the
    shift between the two PSEs with its profile-likelihood interval; the proportion of
    "first" answers is given beside it.

    Parameters
    ----------
    levels : sequence of float
        The comparison's level in each trial (e.g. its rendered m2, kg).
    intervals : sequence of {1, 2}
        The lift that rendered the comparison.
    answers : sequence of {"first", "second"} or of bool
        The lift that felt heavier, or (booleans) whether the comparison was judged
        heavier.
    model : {"cumnormal", "logistic"}, default "cumnormal"
        The sigmoid F, in PSE/JND form as in :func:`fit_psychometric`.
    ci : float, default 0.95
        Level of ``bias_ci`` and ``p_first_ci``.
    lapse_max : float, default 0.1
        Upper bound of the (symmetric) lapse rate.

    Returns
    -------
    OrderBias

    Raises
    ------
    ValueError
        Sequences of different lengths, fewer than 2 trials, intervals other than 1/2,
        answers other than "first"/"second" or booleans, non-finite levels, or a bad
        model, ci or lapse_max.

    Examples
    --------
    A comparison in the second lift is judged heavier more often at every level:

    >>> levels, intervals, heavier = [], [], []
    >>> for interval, counts in ((1, [0, 1, 3, 5, 7]), (2, [1, 3, 5, 7, 8])):
    ...     for level, k in zip([0.026, 0.028, 0.030, 0.032, 0.034], counts):
    ...         levels += [level] * 8
    ...         intervals += [interval] * 8
    ...         heavier += [True] * k + [False] * (8 - k)
    >>> res = order_bias(levels, intervals, heavier)
    >>> res.status, round(res.bias_kg, 4), round(res.bias_jnd, 2)
    ('ok', 0.0011, 0.64)
    """
    if model not in ("cumnormal", "logistic"):
        raise ValueError(f"model must be 'cumnormal' or 'logistic'; got {model!r}")
    if not 0.0 < ci < 1.0:
        raise ValueError(f"ci must lie in (0, 1); got {ci!r}")
    if not 0.0 < lapse_max < 0.5:
        raise ValueError(f"lapse_max must lie in (0, 0.5); got {lapse_max!r}")
    x = np.asarray(levels, dtype=float)
    iv = np.asarray(intervals)
    ans = list(answers)
    if x.ndim != 1 or iv.shape != x.shape or len(ans) != x.size:
        raise ValueError(
            f"levels, intervals and answers must be 1-D of equal length; got {x.shape}, {iv.shape}, {len(ans)}"
        )
    if x.size < 2:
        raise ValueError("order_bias needs at least 2 trials")
    if not np.isfinite(x).all():
        raise ValueError("levels must be finite numbers")
    if not np.isin(iv, (1, 2)).all():
        raise ValueError("intervals must be 1 or 2 (the lift that rendered the comparison)")
    if all(isinstance(a, (bool, np.bool_)) for a in ans):
        heavier = np.asarray(ans, dtype=bool)
    else:
        heavier = comparison_heavier(iv, ans)
    said_first = np.where(iv == 1, heavier, ~heavier)
    n = int(x.size)
    k_first = int(said_first.sum())
    n1, n2 = int((iv == 1).sum()), int((iv == 2).sum())
    base = dict(
        p_first=k_first / n,
        p_first_ci=_wilson(k_first, n, ci),
        n_trials=n,
        n_comparison_first=n1,
        n_comparison_second=n2,
        model=model,
        ci=ci,
    )
    empty = dict(
        bias_kg=None, bias_ci=None, bias_jnd=None, pse=None, pse_first=None, pse_second=None, jnd=None, lapse=None
    )
    if n1 == 0 or n2 == 0:
        note = "Every trial had the comparison in the same lift: the bias cannot be told apart from the PSE."
        return OrderBias(status="one_interval", log_likelihood=None, notes=[note], **empty, **base)
    if np.unique(x).size < 2:
        raise ValueError("levels needs at least 2 distinct comparison levels")

    pooled = fit_psychometric(*pool_trials(x, heavier), model=model, n_boot=0, ci=ci, lapse_max=lapse_max)
    if pooled.status not in ("ok", "extrapolated") or pooled.pse is None or pooled.jnd is None:
        note = f"The pooled psychometric function is {pooled.status}: there is no slope to measure a shift against."
        return OrderBias(status=pooled.status, log_likelihood=None, notes=[note, *pooled.notes], **empty, **base)

    s = np.where(iv == 2, 1.0, -1.0)
    cells = np.unique(np.column_stack([x, s]), axis=0, return_inverse=True)
    (xs, ss), inv = cells[0].T, cells[1].ravel()
    k = np.bincount(inv, weights=heavier.astype(float), minlength=xs.size)
    m = np.bincount(inv, minlength=xs.size).astype(float)
    ux = np.unique(x)
    span = ux[-1] - ux[0]
    lo = np.array([ux[0] - span, np.log(np.diff(ux).min() / 50.0), -span, 0.0])
    hi = np.array([ux[-1] + span, np.log(2.0 * span), span, lapse_max])
    joint = _Joint(xs, ss, k, m, model, lo, hi)
    start = np.array([pooled.pse, np.log(pooled.jnd), 0.0, pooled.lapse])
    theta, ll, ok = joint.maximize(start)
    # A second start on the other side guards against a local maximum of the shift.
    for b0 in (-0.5 * pooled.jnd, 0.5 * pooled.jnd):
        t2, l2, ok2 = joint.maximize(np.array([pooled.pse, np.log(pooled.jnd), b0, pooled.lapse]))
        if l2 > ll + 1e-9:
            theta, ll, ok = t2, l2, ok2
    pse, nu, bias, lam = (float(v) for v in theta)
    jnd = float(np.exp(nu))
    if jnd < np.diff(ux).min() / 20.0:
        note = (
            "The answers at each comparison position switch from all one way to all the other between two "
            "levels: the shift is not estimable more finely than the level spacing."
        )
        return OrderBias(status="separated", log_likelihood=None, notes=[note], **empty, **base)
    if not ok:
        note = "The joint fit did not converge; no estimates."
        return OrderBias(status="not_converged", log_likelihood=None, notes=[note], **empty, **base)

    crit = float(stats.chi2.ppf(ci, 1))

    def excess(b: float) -> float:
        # Every profile point starts from the maximum, so its value does not depend on
        # the order of evaluation (brentq re-evaluates its bracket).
        _, lp, _ = joint.maximize(theta, fixed_bias=b)
        return 2.0 * (ll - lp) - crit

    ends: list[float | None] = []
    for side in (-1.0, 1.0):
        step, inner, end = 0.25 * jnd, bias, None
        while True:
            outer = float(np.clip(inner + side * step, lo[2], hi[2]))
            if excess(outer) > 0:
                try:
                    end = float(optimize.brentq(excess, min(inner, outer), max(inner, outer), xtol=1e-4 * jnd))
                except ValueError:  # the profile is not monotone between them: keep the outer point
                    end = outer
                break
            if outer in (lo[2], hi[2]):
                break
            inner, step = outer, 2.0 * step
        ends.append(end)
    notes: list[str] = []
    if None in ends:
        notes.append("The bias interval is open on one side: the profile stays above the cut to the edge of its range.")
    return OrderBias(
        status="ok",
        bias_kg=bias,
        bias_ci=(ends[0], ends[1]),
        bias_jnd=bias / jnd,
        pse=pse,
        pse_first=pse + bias,
        pse_second=pse - bias,
        jnd=jnd,
        lapse=lam,
        log_likelihood=ll,
        notes=notes,
        **base,
    )
