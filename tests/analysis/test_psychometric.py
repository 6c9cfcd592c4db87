"""Psychometric fits against statsmodels GLM and a direct scipy.optimize ML fit."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import optimize, special, stats

from app.analysis import fit_psychometric

from .conftest import close

LEVELS = np.array([0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.07])
HEAVIER = np.array([1, 3, 6, 11, 15, 18, 19])
TOTAL = np.full(7, 20)
CDF = {"logistic": special.expit, "cumnormal": special.ndtr}


def _scipy_ml(model, x, k, n):
    """Direct ML fit of (pse, log scale) with Nelder-Mead, then polished with BFGS."""

    def nll(theta):
        pse, log_s = theta
        mu = np.clip(CDF[model]((x - pse) / np.exp(log_s)), 1e-15, 1 - 1e-15)
        return -(k * np.log(mu) + (n - k) * np.log1p(-mu)).sum()

    start = optimize.minimize(
        nll,
        [x.mean(), np.log(np.ptp(x) / 4)],
        method="Nelder-Mead",
        options=dict(xatol=1e-12, fatol=1e-14, maxiter=20000),
    )
    best = optimize.minimize(nll, start.x, method="BFGS", options=dict(gtol=1e-10))
    return best.x[0], np.exp(best.x[1]), best.fun


@pytest.mark.parametrize("model", ["logistic", "cumnormal"])
def test_matches_direct_scipy_ml_fit(model):
    fit = fit_psychometric(LEVELS, HEAVIER, TOTAL, model=model, n_boot=0)
    pse, scale, nll = _scipy_ml(model, LEVELS, HEAVIER, TOTAL)
    q75 = special.logit(0.75) if model == "logistic" else special.ndtri(0.75)
    # An optimiser stops near, not at, the flat maximum: 1e-6 on the parameters ...
    close([fit.pse, fit.jnd], [pse, q75 * scale], rtol=1e-6)
    # ... while the likelihood itself agrees far tighter.
    binom = (special.gammaln(TOTAL + 1) - special.gammaln(HEAVIER + 1) - special.gammaln(TOTAL - HEAVIER + 1)).sum()
    close(fit.log_likelihood, binom - nll, rtol=1e-10)
    assert fit.converged and not fit.extrapolated


@pytest.mark.parametrize("model,link", [("logistic", "Logit"), ("cumnormal", "Probit")])
def test_matches_statsmodels_glm(model, link):
    sm = pytest.importorskip("statsmodels.api")
    fam = sm.families.Binomial(link=getattr(sm.families.links, link)())
    glm = sm.GLM(np.column_stack([HEAVIER, TOTAL - HEAVIER]), sm.add_constant(LEVELS), family=fam).fit(tol=1e-14)
    fit = fit_psychometric(LEVELS, HEAVIER, TOTAL, model=model, n_boot=0)
    b0, b1 = glm.params
    close([fit.intercept, fit.coef], [b0, b1])
    close([fit.deviance, fit.log_likelihood], [glm.deviance, glm.llf])
    close(fit.pse, -b0 / b1)
    close(fit.p_deviance, stats.chi2.sf(glm.deviance, 5))
    density = 0.25 if model == "logistic" else stats.norm.pdf(0)
    close(fit.slope, density * b1)
    # JND = 75 % point - 50 % point, read off the fitted curve.
    x75 = optimize.brentq(lambda v: fit.predict(v) - 0.75, 0.0, 0.1, xtol=1e-15)
    close(fit.jnd, x75 - fit.pse, rtol=1e-9)


def test_bootstrap_is_reproducible_per_seed():
    a = fit_psychometric(LEVELS, HEAVIER, TOTAL, n_boot=300, seed=7)
    b = fit_psychometric(LEVELS, HEAVIER, TOTAL, n_boot=300, seed=7)
    c = fit_psychometric(LEVELS, HEAVIER, TOTAL, n_boot=300, seed=8)
    assert a.pse_ci == b.pse_ci and a.jnd_ci == b.jnd_ci
    assert a.pse_ci != c.pse_ci
    assert a.pse_ci[0] < a.pse < a.pse_ci[1] and a.jnd_ci[0] < a.jnd < a.jnd_ci[1]
    assert a.n_boot == 300 and a.n_boot_failed == 0


def test_bootstrap_matches_refitting_each_sample():
    fit = fit_psychometric(LEVELS, HEAVIER, TOTAL, n_boot=40, seed=3, ci=0.9)
    rng = np.random.default_rng(3)
    draws = rng.binomial(TOTAL, fit.predict(LEVELS), size=(40, LEVELS.size))
    pses = [fit_psychometric(LEVELS, k, TOTAL, n_boot=0).pse for k in draws]
    close(fit.pse_ci, np.quantile(pses, [0.05, 0.95]), rtol=1e-9)


def test_extrapolated_and_separated():
    far = fit_psychometric(LEVELS, [0, 1, 1, 2, 3, 3, 4], TOTAL, n_boot=0)
    assert far.converged and far.extrapolated and far.pse > LEVELS.max()
    separated = fit_psychometric(LEVELS, [0, 0, 0, 0, 20, 20, 20], TOTAL, n_boot=10)
    assert not separated.converged and separated.pse_ci is None


def test_two_levels_have_no_deviance_test():
    fit = fit_psychometric([0.02, 0.06], [4, 15], [20, 20], n_boot=0)
    assert fit.df == 0 and fit.p_deviance is None
    close(fit.predict([0.02, 0.06]), [0.2, 0.75], rtol=1e-9)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(n_heavier=[1, 2, 30]), "0..n_total"),
        (dict(n_heavier=[1, 2.5, 3]), "whole numbers"),
        (dict(levels=[0.1, 0.1, 0.1]), "2 distinct"),
        (dict(model="weibull"), "model"),
        (dict(ci=1.5), "ci"),
        (dict(n_total=[10, 10]), "equal length"),
    ],
)
def test_bad_input(kwargs, match):
    args = dict(levels=[0.01, 0.02, 0.03], n_heavier=[1, 2, 3], n_total=[10, 10, 10], n_boot=0)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        fit_psychometric(**args)
