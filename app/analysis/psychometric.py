"""Psychometric functions: binomial maximum likelihood with guess and lapse rates, profile intervals."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import special, stats

__all__ = ["PsychometricFit", "fit_psychometric", "pool_trials", "MODELS", "STATUSES"]

#: Sigmoid families of the psychometric function.
MODELS = ("logistic", "cumnormal", "weibull")
#: What a fit can report about itself, from best to worst.
STATUSES = ("ok", "extrapolated", "separated", "flat", "not_converged")

_LN3 = float(np.log(3.0))  # logit(0.75)
_Z75 = float(special.ndtri(0.75))
# Weibull in log units: F(u) = 1 - exp(-exp(kappa (u - mu) + ln ln 2)), F(mu) = 1/2.
_LNLN2 = float(np.log(np.log(2.0)))
_W_HI = float(np.log(2.0))  # kappa (u75 - mu)
_W_LO = float(np.log(np.log(4.0 / 3.0) / np.log(2.0)))  # kappa (u25 - mu)
_P_EPS = 1e-12
_AT_BOUND = 1e-6  # relative distance to a bound that counts as "at the bound"
_STALL = 10  # ascent steps in a row without gain that end a fit on a flat ridge
# A fit whose log likelihood a step at its PSE matches within this is a step: separated.
_STEP_LIKE = 1e-4
_RISE = (0.05, 0.95)  # the part of the sigmoid F a tested level must fall in to resolve the slope


# ----------------------------------------------------------------------------- the model


@dataclass(frozen=True)
class _Spec:
    """One fitting problem: the model, the levels and the bounds of (mu, nu, lapse)."""

    model: str
    u: np.ndarray  # levels (logistic, cumnormal) or log levels (weibull)
    n: np.ndarray
    guess: float
    lapse_mode: str  # "free", "equal" or "fixed"
    lapse_value: float
    lo: np.ndarray  # bounds of (mu, nu, lapse)
    hi: np.ndarray

    @property
    def free_mask(self) -> np.ndarray:
        return np.array([True, True, self.lapse_mode != "fixed"])


def _weibull_s(rho: np.ndarray) -> np.ndarray:
    """s = 1 / kappa of the log-Weibull whose log(JND / PSE) is ``rho``.

    JND / PSE = H(s) = (exp(a s) - exp(b s)) / 2 with a = ln 2 and b = ln(ln(4/3) / ln 2),
    increasing from 0 to infinity; Newton on ln H(s) = rho (concave in s) converges
    from s = 2 e^rho / (a - b), the small-ratio limit.
    """
    s = np.minimum(2.0 * np.exp(rho) / (_W_HI - _W_LO), 50.0)
    for _ in range(60):
        ea, eb = np.exp(_W_HI * s), np.exp(_W_LO * s)
        H = 0.5 * (ea - eb)
        dH = 0.5 * (_W_HI * ea - _W_LO * eb)
        step = (np.log(H) - rho) * H / dH
        s = np.maximum(s - step, 0.5 * s)
        if np.all(np.abs(step) <= 1e-13 * s):
            break
    return s


def _core(spec: _Spec, theta: np.ndarray, second: bool = False):
    """The sigmoid at every level and the derivatives of its predictor eta.

    Returns F, f = dF/deta, and [eta_mu, eta_nu] (each (B, L)); with ``second`` also
    f' = d2F/deta2 and [eta_mumu, eta_munu, eta_nunu].
    """
    mu, nu = theta[:, 0:1], theta[:, 1:2]
    u = spec.u[None, :]
    if spec.model == "weibull":
        # eta = kappa(rho) (u - mu) + ln ln 2, rho = nu - mu = log(JND / PSE), kappa = 1 / s.
        rho = nu - mu
        s = _weibull_s(rho)
        ea, eb = np.exp(_W_HI * s), np.exp(_W_LO * s)
        H = 0.5 * (ea - eb)
        H1 = 0.5 * (_W_HI * ea - _W_LO * eb)
        kappa = 1.0 / s
        s_r = H / H1
        d = u - mu
        k_r = -s_r / (s * s)
        eta = kappa * d + _LNLN2
        e = np.exp(np.minimum(eta, 700.0))
        F = -np.expm1(-e)
        f = e * np.exp(-e)
        first = [-kappa - d * k_r, d * k_r]
        if not second:
            return F, f, first
        H2 = 0.5 * (_W_HI**2 * ea - _W_LO**2 * eb)
        s_rr = s_r * (1.0 - H * H2 / (H1 * H1))
        k_rr = -s_rr / (s * s) + 2.0 * s_r * s_r / (s * s * s)
        sec = [2.0 * k_r + d * k_rr, -k_r - d * k_rr, d * k_rr]
        return F, f, first, f * (1.0 - e), sec
    q = _LN3 if spec.model == "logistic" else _Z75
    kappa = q * np.exp(-nu)
    eta = kappa * (u - mu)
    if spec.model == "logistic":
        F = special.expit(eta)
        f = F * (1.0 - F)
        fp = f * (1.0 - 2.0 * F) if second else None
    else:
        F = special.ndtr(eta)
        f = np.exp(-0.5 * eta * eta) * (1.0 / np.sqrt(2.0 * np.pi))
        fp = -eta * f if second else None
    first = [np.broadcast_to(-kappa, eta.shape), -eta]
    if not second:
        return F, f, first
    return F, f, first, fp, [np.zeros_like(eta), np.broadcast_to(kappa, eta.shape), eta]


def _asymptotes(spec: _Spec, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if spec.lapse_mode == "fixed":
        lam = np.full((theta.shape[0], 1), spec.lapse_value)
    else:
        lam = theta[:, 2:3]
    gamma = lam if spec.lapse_mode == "equal" else np.full_like(lam, spec.guess)
    return gamma, lam


def _prob(spec: _Spec, theta: np.ndarray) -> np.ndarray:
    F = _core(spec, theta)[0]
    gamma, lam = _asymptotes(spec, theta)
    return gamma + (1.0 - gamma - lam) * F


def _loglik(spec: _Spec, k: np.ndarray, P: np.ndarray) -> np.ndarray:
    P = np.clip(P, _P_EPS, 1.0 - _P_EPS)
    return (special.xlogy(k, P) + special.xlogy(spec.n - k, 1.0 - P)).sum(axis=-1)


def _score_info(spec: _Spec, k: np.ndarray, theta: np.ndarray, observed: bool = False):
    """Log likelihood (B,), score (B, 3) and information (B, 3, 3): expected, or observed
    (minus the Hessian) with ``observed``."""
    F, f, eta1, *rest = _core(spec, theta, second=observed)
    gamma, lam = _asymptotes(spec, theta)
    scale = 1.0 - gamma - lam
    P = np.clip(gamma + scale * F, _P_EPS, 1.0 - _P_EPS)
    dP = np.zeros((3, *P.shape))
    dP[0] = scale * f * eta1[0]
    dP[1] = scale * f * eta1[1]
    lapse_sign = {"free": 1.0, "equal": 2.0}.get(spec.lapse_mode, 0.0)
    if spec.lapse_mode == "free":
        dP[2] = -F
    elif spec.lapse_mode == "equal":
        dP[2] = 1.0 - 2.0 * F
    n = spec.n
    q = 1.0 - P
    resid = k / P - (n - k) / q
    score = np.einsum("jbl,bl->bj", dP, resid)
    ll = (special.xlogy(k, P) + special.xlogy(n - k, q)).sum(axis=-1)
    if not observed:
        info = np.einsum("jbl,kbl,bl->bjk", dP, dP, n / (P * q))
        return ll, score, info
    fp, eta2 = rest
    # -d2l = sum (k/P^2 + (n-k)/q^2) P_i P_j - resid P_ij
    curv = k / (P * P) + (n - k) / (q * q)
    info = np.einsum("jbl,kbl,bl->bjk", dP, dP, curv)
    P_mm = scale * (fp * eta1[0] * eta1[0] + f * eta2[0])
    P_mn = scale * (fp * eta1[0] * eta1[1] + f * eta2[1])
    P_nn = scale * (fp * eta1[1] * eta1[1] + f * eta2[2])
    info[:, 0, 0] -= (resid * P_mm).sum(axis=-1)
    info[:, 0, 1] -= (resid * P_mn).sum(axis=-1)
    info[:, 1, 1] -= (resid * P_nn).sum(axis=-1)
    info[:, 1, 0] = info[:, 0, 1]
    if lapse_sign:
        for j in (0, 1):
            cross = -(resid * (-lapse_sign * f * eta1[j])).sum(axis=-1)
            info[:, j, 2] += cross
            info[:, 2, j] += cross
    return ll, score, info


def _maximize(spec: _Spec, k: np.ndarray, theta: np.ndarray, free: np.ndarray, max_iter: int = 200):
    """Box-constrained Newton ascent with Levenberg-Marquardt damping, for B problems at once.

    ``free`` is a (3,) or (B, 3) mask; the other coordinates stay as given (that is how
    the profiles hold mu or nu). Near the maximum, Newton on the observed information
    (the score's finite-difference Jacobian) converges quadratically where Fisher
    scoring crawls along the ridge between slope and lapse; the expected (Fisher)
    information is the fallback wherever the observed one is not positive definite.
    Returns theta (B, 3), log likelihood (B,), converged (B,).
    """
    theta = np.clip(np.array(theta, dtype=float), spec.lo, spec.hi)
    B = theta.shape[0]
    free = np.broadcast_to(np.asarray(free, dtype=bool), (B, 3))
    span = np.where(spec.hi > spec.lo, spec.hi - spec.lo, 1.0)
    eye = np.eye(3)
    tau = np.full(B, 1e-3)
    converged = np.zeros(B, dtype=bool)
    stalled = np.zeros(B, dtype=np.intp)
    ll = _loglik(spec, k, _prob(spec, theta))
    a = np.arange(B)
    for _ in range(max_iter):
        if a.size == 0:
            break
        th, ka = theta[a], k[a]
        ll_a, g, obs = _score_info(spec, ka, th, observed=True)
        at_lo = (th <= spec.lo + 1e-12 * span) & (g < 0)
        at_hi = (th >= spec.hi - 1e-12 * span) & (g > 0)
        hold = at_lo | at_hi | ~free[a]
        held = hold[:, :, None] | hold[:, None, :]
        definite = _positive_definite(np.where(held, eye, obs))
        if not definite.all():
            info = _score_info(spec, ka, th)[2]
            obs = np.where(definite[:, None, None], obs, info)
        info = np.where(held, 0.0, obs)
        g = np.where(hold, 0.0, g)
        diag = np.einsum("bjj->bj", info)
        improved = np.zeros(a.size, dtype=bool)
        new_th, new_ll = th.copy(), ll_a.copy()
        t = tau[a]
        for _try in range(8):
            todo = np.flatnonzero(~improved)
            if todo.size == 0:
                break
            A = info[todo] + (t[todo, None] * diag[todo] + 1e-12 + hold[todo])[:, :, None] * eye
            step = np.linalg.solve(A, g[todo][:, :, None])[:, :, 0]
            cand = np.clip(th[todo] + step, spec.lo, spec.hi)
            cand_ll = _loglik(spec, ka[todo], _prob(spec, cand))
            ok = cand_ll >= ll_a[todo]
            new_th[todo[ok]] = cand[ok]
            new_ll[todo[ok]] = cand_ll[ok]
            improved[todo[ok]] = True
            t[todo[~ok]] *= 10.0
        tau[a] = np.where(improved, np.maximum(t / 5.0, 1e-9), t)
        moved = (np.abs(new_th - th) / span).max(axis=1)
        gain = new_ll - ll_a
        theta[a], ll[a] = new_th, new_ll
        # Settled: the step neither moves (relative to the box) nor gains, or no ascent
        # step exists any more (a numerical maximum, flat or on a bound), or the steps
        # still move but have gained nothing for _STALL steps in a row: a ridge along
        # which the likelihood no longer changes (a step function with lapses: the JND
        # runs towards 0 while the fit stays the same; `_fit_many` calls it separated).
        stalled[a] = np.where(gain < 1e-10, stalled[a] + 1, 0)
        done = ((moved < 1e-9) & (gain < 1e-9)) | ~improved | (np.abs(g).max(axis=1) < 1e-10) | (stalled[a] >= _STALL)
        converged[a[done]] = True
        a = a[~done]
    return theta, ll, converged


def _positive_definite(A: np.ndarray) -> np.ndarray:
    """Sylvester's criterion for a batch of symmetric 3 x 3 matrices (B,)."""
    m1 = A[:, 0, 0]
    m2 = m1 * A[:, 1, 1] - A[:, 0, 1] * A[:, 1, 0]
    return (m1 > 0) & (m2 > 0) & (np.linalg.det(A) > 0)


def _start(spec: _Spec, k: np.ndarray, theta: np.ndarray | None = None) -> np.ndarray:
    """Best point of a coarse (mu, nu) grid per problem (and of ``theta`` if given)."""
    lapse0 = spec.lapse_value if spec.lapse_mode == "fixed" else min(0.01, spec.hi[2])
    mus, nus = np.meshgrid(np.linspace(spec.lo[0], spec.hi[0], 25), np.linspace(spec.lo[1], spec.hi[1], 15))
    grid = np.column_stack([mus.ravel(), nus.ravel(), np.full(mus.size, lapse0)])
    if theta is not None:
        grid = np.vstack([grid, theta])
    P = np.clip(_prob(spec, grid), _P_EPS, 1 - _P_EPS)  # (G, L)
    ll = k @ np.log(P).T + (spec.n - k) @ np.log1p(-P).T  # (B, G)
    return grid[ll.argmax(axis=1)]


def _mle(spec: _Spec, k: np.ndarray, max_iter: int = 200, theta: np.ndarray | None = None):
    return _maximize(spec, k, _start(spec, k, theta), spec.free_mask, max_iter)


# ----------------------------------------------------------------------------- intervals

# Multiples of the Wald standard error at which each profile is first evaluated.
_PROFILE_STEPS = np.array([0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 6.0, 10.0, 20.0])


def _profile_intervals(spec: _Spec, k: np.ndarray, theta: np.ndarray, ll: np.ndarray, crit: float):
    """Profile-likelihood intervals of mu and nu for each of B problems.

    The signed root of the likelihood-ratio statistic, r(psi) = sign(psi - psi_hat)
    sqrt(2 (l_hat - l_p(psi))), is nearly linear in psi; each crossing of
    r = +-sqrt(crit) is bracketed on a ladder of Wald standard errors and refined by
    interpolation in r. The four ends (mu low/high, nu low/high) of every problem are
    searched in one batch. Returns (B, 4) ends, NaN where the profile stays below the
    cut up to the parameter's bound (the interval is open on that side).
    """
    B = theta.shape[0]
    _, _, info = _score_info(spec, k, theta)
    fm = spec.free_mask
    sub = np.where(fm[:, None] & fm[None, :], info, 0.0) + np.diag(~fm * 1.0) + 1e-12 * np.eye(3)
    cov = np.linalg.pinv(sub)
    span = spec.hi - spec.lo
    se = np.sqrt(np.maximum(np.stack([cov[:, 0, 0], cov[:, 1, 1]], axis=1), 0.0))  # (B, 2)
    # Floors: a fraction of the level spacing for mu, 0.02 (2 %) for log JND; a separated
    # fit's information would otherwise put the whole ladder inside the gap.
    floor = np.array([np.diff(np.unique(spec.u)).min() / 20.0, 0.02])
    se = np.clip(np.nan_to_num(se, nan=1.0, posinf=1.0), floor, span[:2] / 4)
    coords = np.array([0, 0, 1, 1])
    sides = np.array([-1.0, 1.0, -1.0, 1.0])
    bounds = np.where(sides < 0, spec.lo[coords], spec.hi[coords])  # (4,)
    psi0 = theta[:, coords]  # (B, 4)
    steps = psi0[:, :, None] + sides[None, :, None] * se[:, coords, None] * _PROFILE_STEPS
    ladder = np.concatenate([steps, np.broadcast_to(bounds[None, :, None], (B, 4, 1))], axis=2)
    lower, upper = spec.lo[coords][None, :, None], spec.hi[coords][None, :, None]
    ladder = np.clip(ladder, lower, upper)  # (B, 4, S), the last rung on the bound
    S = ladder.shape[2]
    masks = np.tile(fm, (4, 1))
    masks[[0, 1], 0] = False
    masks[[2, 3], 1] = False  # (4, 3): which coordinates each end optimises

    def profile(start: np.ndarray, psi: np.ndarray, which: np.ndarray):
        """l_p at psi (M,) for ends ``which`` (M,), from starts (M, 3) of rows ``rows``."""
        th = start.copy()
        th[np.arange(psi.size), coords[which]] = psi
        return _maximize(spec, k_rows, th, masks[which])[:2]

    rows = np.repeat(np.arange(B), 4 * S)
    which = np.tile(np.repeat(np.arange(4), S), B)
    k_rows = k[rows]
    th, lp = profile(theta[rows], ladder.ravel(), which)
    r = np.sqrt(np.maximum(2.0 * (ll[rows] - lp), 0.0)).reshape(B, 4, S)
    th = th.reshape(B, 4, S, 3)
    target = np.sqrt(crit)
    crossed = r >= target
    has = crossed.any(axis=2)
    first = np.where(has, crossed.argmax(axis=2), S - 1)
    bi, ei = np.meshgrid(np.arange(B), np.arange(4), indexing="ij")
    prev = np.maximum(first - 1, 0)
    a_psi = np.where(first > 0, ladder[bi, ei, prev], psi0)
    a_r = np.where(first > 0, r[bi, ei, prev], 0.0)
    b_psi, b_r = ladder[bi, ei, first], r[bi, ei, first]
    b_th = th[bi, ei, first]
    rows = np.repeat(np.arange(B), 4)
    which = np.tile(np.arange(4), B)
    k_rows = k[rows]
    for _ in range(3):
        frac = np.clip((target - a_r) / np.maximum(b_r - a_r, 1e-300), 0.05, 0.95)
        mid = a_psi + frac * (b_psi - a_psi)
        mth, mlp = profile(b_th.reshape(-1, 3), mid.ravel(), which)
        mr = np.sqrt(np.maximum(2.0 * (ll[rows] - mlp), 0.0)).reshape(B, 4)
        above = mr >= target
        b_psi, b_r = np.where(above, mid, b_psi), np.where(above, mr, b_r)
        a_psi, a_r = np.where(above, a_psi, mid), np.where(above, a_r, mr)
        b_th = np.where(above[:, :, None], mth.reshape(B, 4, 3), b_th)
    frac = np.clip((target - a_r) / np.maximum(b_r - a_r, 1e-300), 0.0, 1.0)
    ends = a_psi + frac * (b_psi - a_psi)
    return np.where(has, ends, np.nan)


# ----------------------------------------------------------------------------- result


@dataclass(frozen=True)
class PsychometricFit:
    """Maximum-likelihood psychometric function ``P(x) = guess + (1 - guess - lapse) F(x)``.

    ``F`` is the sigmoid (``model``) with ``F(pse) = 1/2``; the PSE and the JND are
    properties of ``F``, so guessing and lapses do not bias them.

    Attributes
    ----------
    model : {"logistic", "cumnormal", "weibull"}
    status : {"ok", "extrapolated", "separated", "flat", "not_converged"}
        ``"ok"``: PSE inside the tested levels. ``"extrapolated"``: the PSE lies outside
        them (``pse`` None when not even its side of the range is located, e.g. every
        answer "lighter"). ``"separated"``: the answers jump from all "lighter" to all
        "heavier" between two levels; the PSE is the midpoint of that gap (or the one
        level between them whose answers are mixed), the JND is not estimable (``jnd``
        None; ``jnd_ci`` gives the upper limit only).
        ``"flat"``: the answers do not depend on the level; no PSE or JND.
        ``"not_converged"``: the optimiser did not settle; no estimates.
    pse : float or None
        The level at which ``F = 1/2``: for a yes/no or "which was heavier" task (guess
        0) the point of subjective equality; with ``guess = 0.5`` (percent correct) the
        threshold at 75 % correct.
    jnd : float or None
        ``(x75 - x25) / 2`` of ``F``: for the symmetric models the 75 % point minus the
        50 % point.
    weber : float or None
        ``jnd / pse`` (None unless both exist and the PSE is positive).
    guess, lapse : float
        Lower and upper asymptote (fixed or fitted).
    slope : float or None
        dP/dx at the PSE.
    intercept, coef : float or None
        Linear predictor ``F^-1(F(x)) = intercept + coef * x`` of the logistic and
        cumulative-normal models (for Weibull, of ``log x``).
    deviance : float
        Against the saturated binomial model.
    df : int
        Levels minus the fitted parameters.
    p_deviance : float or None
        ``chi2.sf(deviance, df)``; None when ``df < 1``.
    p_deviance_boot : float or None
        Parametric-bootstrap p value of the deviance, ``(1 + #{dev* >= dev}) / (1 + B)``
        over ``n_boot`` datasets drawn from the fit and refitted; None when ``n_boot``
        is 0 or there is no fit.
    log_likelihood : float
        Binomial log likelihood including the binomial coefficients.
    converged : bool
    extrapolated : bool
        The PSE lies outside the tested levels (or could not be located).
    ci : float
        Level of the intervals.
    ci_method : str
        ``"profile"``: profile-likelihood intervals (likelihood-ratio test inverted,
        chi-square with 1 df).
    pse_ci, jnd_ci : tuple or None
        The intervals; a side is None when the interval is open there (the profile
        does not fall below the cut within the parameter's range).
    n_boot, n_boot_failed : int
        Bootstrap datasets for the deviance test, and how many of them failed to fit.
    seed : int or None
    levels, n_heavier, n_total : ndarray
    notes : list of str
        Why a value is missing, in words.
    """

    model: str
    status: str
    pse: float | None
    jnd: float | None
    weber: float | None
    guess: float
    lapse: float
    slope: float | None
    intercept: float | None
    coef: float | None
    deviance: float
    df: int
    p_deviance: float | None
    p_deviance_boot: float | None
    log_likelihood: float
    converged: bool
    extrapolated: bool
    ci: float
    ci_method: str
    pse_ci: tuple[float | None, float | None] | None
    jnd_ci: tuple[float | None, float | None] | None
    n_boot: int
    n_boot_failed: int
    seed: int | None
    levels: np.ndarray
    n_heavier: np.ndarray
    n_total: np.ndarray
    notes: list[str] = field(default_factory=list)
    _theta: tuple[float, float, float] | None = field(default=None, repr=False)
    _spec: Any = field(default=None, repr=False)

    def predict(self, x: float | Sequence[float]) -> np.ndarray:
        """P(heavier) (or P(correct)) at stimulus level(s) ``x``; NaN without a fit.

        Parameters
        ----------
        x : float or sequence of float

        Returns
        -------
        ndarray
        """
        x = np.atleast_1d(np.asarray(x, dtype=float))
        if self._theta is None:
            return np.full(x.shape, np.nan)
        spec = self._spec
        u = np.log(np.where(x > 0, x, np.nan)) if spec.model == "weibull" else x
        one = _Spec(spec.model, u, np.ones_like(u), spec.guess, spec.lapse_mode, spec.lapse_value, spec.lo, spec.hi)
        out = _prob(one, np.array([self._theta]))[0]
        if spec.model == "weibull":
            out = np.where(x > 0, out, self.guess)
        return out

    def as_dict(self) -> dict[str, Any]:
        """The summary fields, JSON-able (no arrays).

        Returns
        -------
        dict
        """
        keys = [
            "model",
            "status",
            "pse",
            "jnd",
            "weber",
            "guess",
            "lapse",
            "slope",
            "deviance",
            "df",
            "p_deviance",
            "p_deviance_boot",
            "converged",
            "extrapolated",
            "ci",
            "ci_method",
            "pse_ci",
            "jnd_ci",
            "n_boot",
            "notes",
        ]
        out = {k: getattr(self, k) for k in keys}
        out["n_trials"] = int(self.n_total.sum())
        for key in ("pse_ci", "jnd_ci"):
            if out[key] is not None:
                out[key] = list(out[key])
        return out


def _validate(levels, n_heavier, n_total, model, n_boot, ci, guess, lapse, lapse_max):
    if model not in MODELS:
        raise ValueError(f"model must be one of {MODELS}; got {model!r}")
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
    if model == "weibull" and (x <= 0).any():
        raise ValueError("the weibull model needs positive levels")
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
    if not (isinstance(guess, (int, float)) and 0.0 <= guess < 1.0):
        raise ValueError(f"guess must be a number in [0, 1); got {guess!r}")
    if not (isinstance(lapse_max, (int, float)) and 0.0 < lapse_max < 0.5):
        raise ValueError(f"lapse_max must lie in (0, 0.5); got {lapse_max!r}")
    if lapse is None:
        lapse = "equal" if guess == 0 else "free"
    if isinstance(lapse, str):
        if lapse not in ("free", "equal"):
            raise ValueError(f"lapse must be 'free', 'equal' or a number; got {lapse!r}")
        if lapse == "equal" and guess != 0:
            raise ValueError("lapse='equal' ties the guess rate to the lapse rate; leave guess at 0")
    elif isinstance(lapse, (int, float)) and not isinstance(lapse, bool):
        if not 0.0 <= lapse < 1.0 - guess:
            raise ValueError(f"a fixed lapse must lie in [0, 1 - guess); got {lapse!r}")
    else:
        raise ValueError(f"lapse must be 'free', 'equal' or a number; got {lapse!r}")
    order = np.argsort(x, kind="stable")
    return x[order], k[order], n[order], lapse


def _make_spec(x, n, model, guess, lapse, lapse_max) -> _Spec:
    """Bounds: the PSE within the tested range widened by the range on each side; the
    JND from 1/50 of the smallest level spacing (steeper is a step: "separated") to
    twice the range (shallower is no dependence: "flat")."""
    ux = np.unique(x)
    if model == "weibull":
        u = np.log(x)
        lux = np.log(ux)
        lrange = lux[-1] - lux[0]
        mu_lo, mu_hi = lux[0] - lrange, lux[-1] + lrange
    else:
        u = x
        mu_lo, mu_hi = ux[0] - (ux[-1] - ux[0]), ux[-1] + (ux[-1] - ux[0])
    rng = ux[-1] - ux[0]
    nu_lo, nu_hi = np.log(np.diff(ux).min() / 50.0), np.log(2.0 * rng)
    if isinstance(lapse, str):
        mode, value = lapse, 0.0
        lam_hi = lapse_max
    else:
        mode, value, lam_hi = "fixed", float(lapse), float(lapse)
    lo = np.array([mu_lo, nu_lo, 0.0 if mode != "fixed" else value])
    hi = np.array([mu_hi, nu_hi, lam_hi])
    return _Spec(model, u, n, float(guess), mode, value, lo, hi)


def _estimates(spec: _Spec, theta: np.ndarray):
    """PSE and JND in stimulus units from (mu, nu)."""
    if spec.model == "weibull":
        return np.exp(theta[..., 0]), np.exp(theta[..., 1])
    return theta[..., 0], np.exp(theta[..., 1])


def _fit_many(spec: _Spec, k: np.ndarray, ci: float = 0.95, intervals: bool = True) -> dict[str, np.ndarray]:
    """Fit B datasets sharing levels and counts: estimates, status codes and intervals.

    Returns arrays: theta, ll, converged, status (index into STATUSES), side (-1: the
    PSE lies below the levels, +1 above, 0 inside or unknown), pse, jnd, pse_lo,
    pse_hi, jnd_lo, jnd_hi (NaN where missing).
    """
    B = k.shape[0]
    theta, ll, conv = _mle(spec, k)
    span = spec.hi - spec.lo
    near_lo = theta <= spec.lo + _AT_BOUND * span
    near_hi = theta >= spec.hi - _AT_BOUND * span
    pse, jnd = _estimates(spec, theta)
    ux = np.unique(spec.u)
    # No dependence on the level: the fit does not beat one constant probability
    # (likelihood ratio below the chi-square cut of the interval level, 1 df).
    crit = float(stats.chi2.ppf(ci, 1))
    n_all, k_all = spec.n.sum(), k.sum(axis=1)
    pbar = k_all / n_all
    l_const = special.xlogy(k_all, pbar) + special.xlogy(n_all - k_all, 1.0 - pbar)
    no_dep = 2.0 * (ll - l_const) < crit
    # ... and then whether the answers lean to one side of the function's midpoint.
    mid = 0.5 * (1.0 + (0.0 if spec.lapse_mode == "equal" else spec.guess))
    p_side = np.minimum(
        1.0, 2.0 * np.minimum(stats.binom.cdf(k_all, n_all, mid), stats.binom.sf(k_all - 1, n_all, mid))
    )
    leans = p_side < 1.0 - ci
    side = np.where(theta[:, 0] > ux[-1], 1, np.where(theta[:, 0] < ux[0], -1, 0))
    outside = side != 0
    status = np.zeros(B, dtype=np.intp)
    status[outside] = 1
    # A step (the steepest JND) at the fitted PSE and lapse fits as well: the answers
    # switch between two levels, apart from lapses, and no slope can be told from a step.
    steepest = theta.copy()
    steepest[:, 1] = spec.lo[1]
    step_like = _loglik(spec, k, _prob(spec, steepest)) >= ll - _STEP_LIKE
    # ... or at most one tested level lies on the function's rise (F within 5-95 %): one
    # level cannot resolve a slope (the JND then falls far below the gap between the
    # levels around the PSE, as in a fit that ends on a flat ridge).
    F = _core(spec, theta)[0]
    on_rise = (_RISE[0] < F) & (_RISE[1] > F)
    unresolved = np.array([np.unique(spec.u[row]).size <= 1 for row in on_rise])
    status[(near_lo[:, 1] | step_like | unresolved) & ~outside] = 2
    lost = near_lo[:, 0] | near_hi[:, 0] | (near_lo[:, 1] & outside)
    status[lost] = 1
    status[no_dep] = 3
    one_sided = no_dep & leans
    status[one_sided] = 1
    side = np.where(one_sided, np.where(pbar < mid, 1, -1), side)
    lost |= one_sided
    status[~conv] = 4
    out = dict(theta=theta, ll=ll, converged=conv, status=status, side=side, pse=pse.copy(), jnd=jnd.copy())
    nan = np.full(B, np.nan)
    out.update(pse_lo=nan.copy(), pse_hi=nan.copy(), jnd_lo=nan.copy(), jnd_hi=nan.copy())
    sep = status == 2
    if sep.any():
        # The PSE is the midpoint of the gap the fitted step falls in; a step fitted at a
        # level whose answers are mixed (all one way below it, all the other above) sits
        # on that level, where P = 1/2.
        mu0 = theta[sep, 0]
        idx = np.clip(np.searchsorted(ux, mu0), 1, ux.size - 1)
        gap_mid = 0.5 * (ux[idx - 1] + ux[idx])
        onehot = (spec.u[:, None] == ux[None, :]).astype(float)
        k_level, n_level = k[sep] @ onehot, spec.n @ onehot
        near = np.argmin(np.abs(mu0[:, None] - ux[None, :]), axis=1)
        rows = np.arange(near.size)
        on_level = np.abs(mu0 - ux[near]) < 0.25 * np.diff(ux).min()
        mixed = (k_level[rows, near] > 0) & (k_level[rows, near] < n_level[near])
        step = np.where(on_level & mixed, ux[near], gap_mid)
        out["pse"][sep] = np.exp(step) if spec.model == "weibull" else step
    no_pse = (status >= 3) | ((status == 1) & lost)
    out["pse"][no_pse] = np.nan
    out["jnd"][(status >= 2) | lost | near_hi[:, 1]] = np.nan
    if intervals:
        w = np.flatnonzero(~no_pse)
        if w.size:
            lo, hi, jlo, jhi = _profile_intervals(spec, k[w], theta[w], ll[w], crit).T
            tr = np.exp if spec.model == "weibull" else (lambda v: v)
            out["pse_lo"][w], out["pse_hi"][w] = tr(lo), tr(hi)
            out["jnd_lo"][w], out["jnd_hi"][w] = np.exp(jlo), np.exp(jhi)
            out["jnd_lo"][sep] = np.nan
    return out


def _deviance(k: np.ndarray, n: np.ndarray, P: np.ndarray) -> np.ndarray:
    P = np.clip(P, _P_EPS, 1.0 - _P_EPS)
    dev = special.xlogy(k, k / (n * P)) + special.xlogy(n - k, (n - k) / (n * (1.0 - P)))
    return 2.0 * dev.sum(axis=-1)


def _opt(v: float) -> float | None:
    return None if not np.isfinite(v) else float(v)


def fit_psychometric(
    levels: Sequence[float],
    n_heavier: Sequence[int],
    n_total: Sequence[int],
    model: str = "logistic",
    n_boot: int = 200,
    seed: int | None = 0,
    ci: float = 0.95,
    *,
    guess: float = 0.0,
    lapse: str | float | None = None,
    lapse_max: float = 0.1,
) -> PsychometricFit:
    """Fit a psychometric function to counts at each level by maximum likelihood.

    ``P(x) = guess + (1 - guess - lapse) F(x)`` with ``F`` a logistic, cumulative
    normal or Weibull sigmoid in (PSE, JND) form. Intervals are profile-likelihood
    intervals; the deviance gets a parametric-bootstrap p value.

    Parameters
    ----------
    levels : sequence of float
        Comparison levels (e.g. kg), at least 2 distinct; repeated levels are fine
        (see :func:`pool_trials` for trial-by-trial data).
    n_heavier : sequence of int
        Times the comparison was judged heavier (or the answer was correct) per level.
    n_total : sequence of int
        Presentations per level (positive).
    model : {"logistic", "cumnormal", "weibull"}, default "logistic"
        The Weibull is fitted on log levels (positive levels only).
    n_boot : int, default 200
        Bootstrap datasets for the deviance's p value (0 to skip); each is refitted
        from the fitted parameters (at most 40 ascent steps; those that do not settle
        are counted in ``n_boot_failed`` and left out).
    seed : int or None, default 0
        Seed of ``numpy.random.default_rng`` for the bootstrap.
    ci : float, default 0.95
        Level of the intervals.
    guess : float, default 0
        Fixed lower asymptote: 0 for yes/no "heavier" and "which was heavier" tasks,
        0.5 for two-interval percent-correct data.
    lapse : {"free", "equal"} or float, optional
        ``"free"``: the upper asymptote's lapse rate fitted in ``[0, lapse_max]``;
        ``"equal"``: guess = lapse, both fitted in ``[0, lapse_max]`` (symmetric lapses of
        a yes/no task); a number fixes it (0 gives the classical GLM). Default
        ``"equal"`` when ``guess`` is 0, else ``"free"``.
    lapse_max : float, default 0.1
        Upper bound of a fitted lapse rate.

    Returns
    -------
    PsychometricFit
        ``status`` says whether PSE and JND could be estimated; values that cannot are
        None, never infinities.

    Raises
    ------
    ValueError
        For sequences of different lengths, fewer than 2 distinct levels, counts that
        are not whole numbers in ``0 <= n_heavier <= n_total``, ``n_total < 1``, an
        unknown model, non-positive levels with the Weibull, ``n_boot < 0``, ``ci``
        outside (0, 1), or a guess or lapse outside its range.

    Examples
    --------
    >>> fit = fit_psychometric([0.02, 0.03, 0.04, 0.05, 0.06], [2, 6, 10, 15, 18], [20] * 5, n_boot=0)
    >>> fit.status, round(fit.pse, 4)
    ('ok', 0.0394)
    """
    x, k, n, lapse = _validate(levels, n_heavier, n_total, model, n_boot, ci, guess, lapse, lapse_max)
    spec = _make_spec(x, n, model, guess, lapse, lapse_max)
    res = _fit_many(spec, k[None, :], ci)
    theta = res["theta"][0]
    status = STATUSES[int(res["status"][0])]
    converged = bool(res["converged"][0])
    notes: list[str] = []
    P = _prob(spec, theta[None])[0]
    deviance = float(_deviance(k[None], n, P[None])[0])
    df = int(x.size - int(spec.free_mask.sum()))
    p_dev = float(stats.chi2.sf(deviance, df)) if df > 0 else None
    Pc = np.clip(P, _P_EPS, 1 - _P_EPS)
    loglik = float(
        (
            special.gammaln(n + 1)
            - special.gammaln(k + 1)
            - special.gammaln(n - k + 1)
            + special.xlogy(k, Pc)
            + special.xlogy(n - k, 1.0 - Pc)
        ).sum()
    )
    gamma, lam = (float(v[0, 0]) for v in _asymptotes(spec, theta[None]))
    pse = _opt(res["pse"][0])
    jnd = _opt(res["jnd"][0])
    if status == "not_converged":
        pse = jnd = None
        notes.append("The maximum-likelihood fit did not converge; no estimates.")
    elif status == "flat":
        notes.append(
            "The answers do not depend on the level (the fit does not beat a constant probability); no PSE or JND."
        )
    elif status == "separated":
        notes.append(
            "The answers switch from all one way to all the other between two levels (apart from the "
            "answers the lapse rate accounts for): the PSE is the midpoint of that gap and the JND is too "
            "small to estimate (only its upper limit is given)."
        )
    elif status == "extrapolated" and pse is None:
        where = "below" if res["side"][0] < 0 else "above"
        notes.append(f"The PSE lies {where} the tested levels, too far out to estimate.")
    elif status == "extrapolated":
        notes.append("The PSE lies outside the tested levels.")
    if pse is not None and jnd is None and status != "separated":
        notes.append("The function is shallower than the tested range can measure; no JND.")

    def interval(lo_key, hi_key, keep):
        if not keep:
            return None
        lo, hi = _opt(res[lo_key][0]), _opt(res[hi_key][0])
        if lo is None and hi is None:
            return None
        return (lo, hi)

    pse_ci = interval("pse_lo", "pse_hi", pse is not None)
    jnd_ci = interval("jnd_lo", "jnd_hi", status in ("ok", "extrapolated", "separated") and pse is not None)
    slope = intercept = coef = None
    if jnd is not None and pse is not None:
        if model == "weibull":
            kappa = float(1.0 / _weibull_s(np.log(np.array(jnd / pse))))
            eta0, dudx = _LNLN2, 1.0 / pse
            f0 = np.exp(eta0) * 0.5  # f(eta) = e^eta exp(-e^eta) with exp(-e^eta) = 1/2 at the PSE
        else:
            kappa = (_LN3 if model == "logistic" else _Z75) / jnd
            eta0, dudx = 0.0, 1.0
            f0 = 0.25 if model == "logistic" else 1.0 / np.sqrt(2.0 * np.pi)
        slope = float((1.0 - gamma - lam) * f0 * kappa * dudx)
        coef = kappa
        intercept = float(eta0 - kappa * theta[0])
    weber = jnd / pse if (jnd is not None and pse is not None and pse > 0) else None

    p_boot, failed = None, 0
    if n_boot and status != "not_converged":
        rng = np.random.default_rng(seed)
        kb = rng.binomial(n.astype(np.int64), np.clip(P, 0.0, 1.0), size=(n_boot, x.size)).astype(float)
        tb, _, cb = _maximize(spec, kb, np.repeat(theta[None], n_boot, axis=0), spec.free_mask, 40)
        devb = _deviance(kb, n, _prob(spec, tb))
        failed = int((~cb).sum())
        ok = cb
        if ok.any():
            p_boot = float((1 + (devb[ok] >= deviance - 1e-9).sum()) / (1 + ok.sum()))

    return PsychometricFit(
        model=model,
        status=status,
        pse=pse,
        jnd=jnd,
        weber=weber,
        guess=gamma,
        lapse=lam,
        slope=slope,
        intercept=intercept,
        coef=coef,
        deviance=deviance,
        df=df,
        p_deviance=p_dev,
        p_deviance_boot=p_boot,
        log_likelihood=loglik,
        converged=converged,
        extrapolated=status == "extrapolated",
        ci=ci,
        ci_method="profile",
        pse_ci=pse_ci,
        jnd_ci=jnd_ci,
        n_boot=int(n_boot),
        n_boot_failed=failed,
        seed=seed,
        levels=x,
        n_heavier=k.astype(int),
        n_total=n.astype(int),
        notes=notes,
        _theta=tuple(float(v) for v in theta),
        _spec=spec,
    )


def pool_trials(levels: Sequence[float], responses: Sequence[bool | int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pool trial-by-trial answers (e.g. all trials of an adaptive track) into counts per level.

    Parameters
    ----------
    levels : sequence of float
        The level of each trial.
    responses : sequence of bool or {0, 1}
        1 (True) where the comparison was judged heavier (or the answer was correct).

    Returns
    -------
    (levels, n_heavier, n_total) : tuple of ndarray
        Distinct levels ascending (levels equal to 12 significant digits are one), with
        their counts: the arguments of :func:`fit_psychometric`.

    Raises
    ------
    ValueError
        For sequences of different lengths, non-finite levels or answers other than 0/1.

    Examples
    --------
    >>> pool_trials([0.03, 0.02, 0.03], [1, 0, 0])
    (array([0.02, 0.03]), array([0, 1]), array([1, 2]))
    """
    x = np.asarray(levels, dtype=float)
    y = np.asarray(responses)
    if x.ndim != 1 or y.shape != x.shape:
        raise ValueError(f"levels and responses must be 1-D of equal length; got {x.shape} and {y.shape}")
    if not np.isfinite(x).all():
        raise ValueError("levels must be finite numbers")
    if y.size and not np.isin(y.astype(float), (0.0, 1.0)).all():
        raise ValueError("responses must be 0/1 or booleans")
    key = np.array([float(f"{v:.12g}") for v in x])
    uniq, inv = np.unique(key, return_inverse=True)
    heavier = np.bincount(inv, weights=y.astype(float), minlength=uniq.size).astype(int)
    total = np.bincount(inv, minlength=uniq.size)
    return uniq, heavier, total
