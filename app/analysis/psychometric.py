"""Psychometric functions for the method of constant stimuli: binomial ML fit and bootstrap."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import special, stats

__all__ = ["PsychometricFit", "fit_psychometric"]

_MODELS = ("logistic", "cumnormal")
_TINY = 1e-300


def _cdf(model: str, eta: np.ndarray) -> np.ndarray:
    return special.expit(eta) if model == "logistic" else special.ndtr(eta)


def _pdf(model: str, eta: np.ndarray) -> np.ndarray:
    if model == "logistic":
        mu = special.expit(eta)
        return mu * (1.0 - mu)
    return np.exp(-0.5 * eta * eta) / np.sqrt(2.0 * np.pi)


def _quantile(model: str, q: float | np.ndarray) -> float | np.ndarray:
    return special.logit(q) if model == "logistic" else special.ndtri(q)


@dataclass(frozen=True)
class PsychometricFit:
    """Maximum-likelihood psychometric function ``P(heavier) = F(b0 + b1 x)``.

    Attributes
    ----------
    model : {"logistic", "cumnormal"}
    pse : float
        Point of subjective equality, the 50 % point ``-b0 / b1``.
    jnd : float
        Just-noticeable difference, the 75 % point minus the 50 % point,
        ``F^-1(0.75) / b1`` (negative if the function falls).
    slope : float
        dP/dx at the PSE, ``F'(0) b1``.
    intercept, coef : float
        ``b0`` and ``b1`` of the linear predictor.
    deviance : float
        Against the saturated binomial model.
    df : int
        Levels minus 2.
    p_deviance : float or None
        ``chi2.sf(deviance, df)``; None when ``df`` is 0.
    log_likelihood : float
        Binomial log likelihood including the binomial coefficients.
    converged : bool
        The fit met its tolerance (False e.g. under complete separation).
    extrapolated : bool
        The PSE lies outside the tested levels.
    ci : float
        Level of the intervals.
    pse_ci, jnd_ci : tuple of float or None
        Percentile intervals from the parametric bootstrap (None when ``n_boot`` is 0 or
        the fit did not converge).
    n_boot : int
        Bootstrap samples drawn.
    n_boot_failed : int
        Samples whose refit did not converge; they are left out of the intervals.
    seed : int or None
    levels, n_heavier, n_total : ndarray
    """

    model: str
    pse: float
    jnd: float
    slope: float
    intercept: float
    coef: float
    deviance: float
    df: int
    p_deviance: float | None
    log_likelihood: float
    converged: bool
    extrapolated: bool
    ci: float
    pse_ci: tuple[float, float] | None
    jnd_ci: tuple[float, float] | None
    n_boot: int
    n_boot_failed: int
    seed: int | None
    levels: np.ndarray
    n_heavier: np.ndarray
    n_total: np.ndarray

    def predict(self, x: float | Sequence[float]) -> np.ndarray:
        """P(heavier) at stimulus level(s) ``x``."""
        x = np.asarray(x, dtype=float)
        return _cdf(self.model, self.intercept + self.coef * x)


def _deviance(k, n, mu):
    """Binomial deviance per row (last axis summed); 0 log 0 = 0."""
    mu = np.clip(mu, _TINY, 1.0 - 1e-16)
    dev = special.xlogy(k, k / (n * mu)) + special.xlogy(n - k, (n - k) / (n * (1.0 - mu)))
    return 2.0 * dev.sum(axis=-1)


def _irls(model: str, x: np.ndarray, k: np.ndarray, n: np.ndarray, max_iter: int = 100, tol: float = 1e-11):
    """Fisher scoring for B binomial GLMs at once.

    ``x`` (L,), ``k`` (B, L), ``n`` (L,). Returns b0, b1, converged, each (B,).
    Step halving keeps the deviance from rising; the logistic case is Newton's method.
    """
    with np.errstate(all="ignore"):  # separated samples overflow; they end unconverged
        return _irls_loop(model, x, k, n, max_iter, tol)


def _irls_loop(model, x, k, n, max_iter, tol):
    B = k.shape[0]
    y = k / n
    # Start from a weighted least-squares line through the empirical quantiles.
    eta = _quantile(model, (k + 0.5) / (n + 1.0))
    w = n * (k + 0.5) * (n - k + 0.5) / (n + 1.0) ** 2
    b0, b1 = _wls(x, eta, w)
    dev = _deviance(k, n, _cdf(model, b0[:, None] + b1[:, None] * x))
    converged = np.zeros(B, dtype=bool)
    active = np.ones(B, dtype=bool)
    for _ in range(max_iter):
        if not active.any():
            break
        a = np.flatnonzero(active)
        eta = b0[a, None] + b1[a, None] * x
        mu = np.clip(_cdf(model, eta), 1e-15, 1.0 - 1e-15)
        d = np.maximum(_pdf(model, eta), _TINY)
        w = n * d * d / (mu * (1.0 - mu))
        z = eta + (y[a] - mu) / d
        nb0, nb1 = _wls(x, z, w)
        ndev = _deviance(k[a], n, _cdf(model, nb0[:, None] + nb1[:, None] * x))
        # Halve the step while the deviance rises (rare; guards the probit start).
        for _half in range(30):
            worse = ~(ndev <= dev[a] + 1e-12 * (1.0 + dev[a]))
            if not worse.any():
                break
            nb0 = np.where(worse, 0.5 * (nb0 + b0[a]), nb0)
            nb1 = np.where(worse, 0.5 * (nb1 + b1[a]), nb1)
            ndev = np.where(worse, _deviance(k[a], n, _cdf(model, nb0[:, None] + nb1[:, None] * x)), ndev)
        step = np.maximum(np.abs(nb0 - b0[a]) / (1.0 + np.abs(nb0)), np.abs(nb1 - b1[a]) / (1.0 + np.abs(nb1)))
        b0[a], b1[a], dev[a] = nb0, nb1, ndev
        done = (step < tol) & np.isfinite(nb0) & np.isfinite(nb1)
        converged[a[done]] = True
        active[a[done]] = False
        # Separation: the coefficients run off to infinity; stop and flag.
        runaway = ~np.isfinite(nb1) | (np.abs(nb1) * np.ptp(x) > 1e3)
        active[a[runaway]] = False
    return b0, b1, converged


def _wls(x, z, w):
    """Weighted least-squares line of each row of ``z`` on ``x`` (closed form, 2 x 2)."""
    sw = w.sum(axis=-1)
    sx = (w * x).sum(axis=-1)
    sxx = (w * x * x).sum(axis=-1)
    sz = (w * z).sum(axis=-1)
    sxz = (w * x * z).sum(axis=-1)
    det = sw * sxx - sx * sx
    with np.errstate(divide="ignore", invalid="ignore"):
        b1 = (sw * sxz - sx * sz) / det
        b0 = (sz - b1 * sx) / sw
    return b0, b1


def fit_psychometric(
    levels: Sequence[float],
    n_heavier: Sequence[int],
    n_total: Sequence[int],
    model: str = "logistic",
    n_boot: int = 1000,
    seed: int | None = 0,
    ci: float = 0.95,
) -> PsychometricFit:
    """Fit a psychometric function to constant-stimuli counts by maximum likelihood.

    Parameters
    ----------
    levels : sequence of float
        Comparison stimulus levels (e.g. kg), at least 2 distinct.
    n_heavier : sequence of int
        Times the comparison was judged heavier at each level.
    n_total : sequence of int
        Presentations at each level (positive).
    model : {"logistic", "cumnormal"}, default "logistic"
        ``F`` is the logistic function or the standard normal CDF.
    n_boot : int, default 1000
        Parametric bootstrap samples for the PSE and JND intervals (0 to skip): counts
        are redrawn from ``Binomial(n_total, fitted P)`` and refitted.
    seed : int or None, default 0
        Seed of ``numpy.random.default_rng``; the same seed gives the same intervals.
    ci : float, default 0.95
        Level of the percentile intervals.

    Returns
    -------
    PsychometricFit

    Raises
    ------
    ValueError
        For sequences of different lengths, fewer than 2 distinct levels, counts that
        are not whole numbers in ``0 <= n_heavier <= n_total``, ``n_total < 1``, an
        unknown model, ``n_boot < 0`` or ``ci`` outside (0, 1).
    """
    if model not in _MODELS:
        raise ValueError(f"model must be one of {_MODELS}; got {model!r}")
    x = np.asarray(levels, dtype=float)
    k = np.asarray(n_heavier, dtype=float)
    n = np.asarray(n_total, dtype=float)
    if not (x.ndim == k.ndim == n.ndim == 1) or not (x.size == k.size == n.size):
        raise ValueError(
            f"levels, n_heavier and n_total must be 1-D of equal length; got {x.shape}, {k.shape}, {n.shape}"
        )
    if not np.isfinite(x).all():
        raise ValueError("levels must be finite numbers")
    if np.unique(x).size < 2:
        raise ValueError("levels needs at least 2 distinct stimulus levels")
    for name, arr in (("n_heavier", k), ("n_total", n)):
        if not np.isfinite(arr).all() or (arr != np.round(arr)).any():
            raise ValueError(f"{name} must hold whole numbers")
    if (n < 1).any():
        raise ValueError("n_total must be at least 1 at every level")
    if ((k < 0) | (k > n)).any():
        bad = int(np.flatnonzero((k < 0) | (k > n))[0])
        raise ValueError(f"n_heavier must lie in 0..n_total; level {x[bad]} has {k[bad]:g} of {n[bad]:g}")
    if not isinstance(n_boot, (int, np.integer)) or n_boot < 0:
        raise ValueError(f"n_boot must be a non-negative integer; got {n_boot!r}")
    if not 0.0 < ci < 1.0:
        raise ValueError(f"ci must lie in (0, 1); got {ci!r}")

    b0, b1, conv = _irls(model, x, k[None, :], n)
    b0, b1, converged = float(b0[0]), float(b1[0]), bool(conv[0])
    mu = _cdf(model, b0 + b1 * x)
    deviance = float(_deviance(k, n, mu))
    df = x.size - 2
    p_dev = float(stats.chi2.sf(deviance, df)) if df > 0 else None
    mu_c = np.clip(mu, _TINY, 1.0 - 1e-16)
    loglik = float(
        (
            special.gammaln(n + 1)
            - special.gammaln(k + 1)
            - special.gammaln(n - k + 1)
            + special.xlogy(k, mu_c)
            + special.xlogy(n - k, 1.0 - mu_c)
        ).sum()
    )
    q75 = float(_quantile(model, 0.75))
    pse = -b0 / b1
    jnd = q75 / b1
    slope = float(_pdf(model, np.array(0.0))) * b1

    pse_ci = jnd_ci = None
    failed = 0
    if n_boot and converged:
        rng = np.random.default_rng(seed)
        kb = rng.binomial(n.astype(np.int64), mu, size=(n_boot, x.size)).astype(float)
        bb0, bb1, bconv = _irls(model, x, kb, n)
        ok = bconv & (bb1 != 0)
        failed = int(n_boot - ok.sum())
        if ok.any():
            lo, hi = (1.0 - ci) / 2.0, (1.0 + ci) / 2.0
            pse_b = -bb0[ok] / bb1[ok]
            jnd_b = q75 / bb1[ok]
            pse_ci = tuple(float(v) for v in np.quantile(pse_b, [lo, hi]))
            jnd_ci = tuple(float(v) for v in np.quantile(jnd_b, [lo, hi]))

    return PsychometricFit(
        model=model,
        pse=float(pse),
        jnd=float(jnd),
        slope=float(slope),
        intercept=b0,
        coef=b1,
        deviance=deviance,
        df=df,
        p_deviance=p_dev,
        log_likelihood=loglik,
        converged=converged,
        extrapolated=bool(not (x.min() <= pse <= x.max())) if np.isfinite(pse) else True,
        ci=ci,
        pse_ci=pse_ci,
        jnd_ci=jnd_ci,
        n_boot=int(n_boot),
        n_boot_failed=failed,
        seed=seed,
        levels=x,
        n_heavier=k.astype(int),
        n_total=n.astype(int),
    )
