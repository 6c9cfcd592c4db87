"""Psychometric fits: the GLM as a special case, lapses, statuses, coverage, psignifit 4."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import statsmodels.api as sm
from scipy import optimize, special, stats

from app.analysis import fit_psychometric, pool_trials
from app.analysis import psychometric as psy

from .conftest import close

LEVELS = np.array([0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.07])
HEAVIER = np.array([1, 3, 6, 11, 15, 18, 19])
TOTAL = np.full(7, 20)
CDF = {"logistic": special.expit, "cumnormal": special.ndtr}


def _scipy_ml(model, x, k, n, lapse_equal=False):
    """Direct ML fit of (pse, log scale[, lapse]) with Nelder-Mead, then polished."""

    def nll(theta):
        lam = theta[2] if lapse_equal else 0.0
        if not 0.0 <= lam <= 0.1:
            return np.inf
        mu = lam + (1 - 2 * lam) * CDF[model]((x - theta[0]) / np.exp(theta[1]))
        mu = np.clip(mu, 1e-15, 1 - 1e-15)
        return -(k * np.log(mu) + (n - k) * np.log1p(-mu)).sum()

    start = [x.mean(), np.log(np.ptp(x) / 4)] + ([0.01] if lapse_equal else [])
    best = optimize.minimize(nll, start, method="Nelder-Mead", options=dict(xatol=1e-12, fatol=1e-14, maxiter=40000))
    best = optimize.minimize(nll, best.x, method="Nelder-Mead", options=dict(xatol=1e-13, fatol=1e-15, maxiter=40000))
    return best.x, best.fun


@pytest.mark.parametrize("model", ["logistic", "cumnormal"])
def test_fixed_zero_lapse_matches_direct_scipy_ml_fit(model):
    fit = fit_psychometric(LEVELS, HEAVIER, TOTAL, model=model, n_boot=0, lapse=0.0)
    (pse, log_s), nll = _scipy_ml(model, LEVELS, HEAVIER, TOTAL)
    q75 = special.logit(0.75) if model == "logistic" else special.ndtri(0.75)
    # An optimiser stops near, not at, the flat maximum: 1e-6 on the parameters ...
    close([fit.pse, fit.jnd], [pse, q75 * np.exp(log_s)], rtol=1e-6)
    # ... while the likelihood itself agrees far tighter.
    binom = (special.gammaln(TOTAL + 1) - special.gammaln(HEAVIER + 1) - special.gammaln(TOTAL - HEAVIER + 1)).sum()
    close(fit.log_likelihood, binom - nll, rtol=1e-10)
    assert fit.status == "ok" and fit.converged and not fit.extrapolated
    assert fit.lapse == 0.0 and fit.guess == 0.0 and fit.ci_method == "profile"


def test_equal_lapse_matches_direct_scipy_ml_fit():
    k = np.array([2, 3, 6, 11, 15, 17, 18])
    fit = fit_psychometric(LEVELS, k, TOTAL, n_boot=0)  # default for guess 0: lapse = guess, free
    (pse, log_s, lam), nll = _scipy_ml("logistic", LEVELS, k, TOTAL, lapse_equal=True)
    close([fit.pse, fit.jnd / np.log(3), fit.lapse], [pse, np.exp(log_s), lam], rtol=1e-4)
    assert fit.guess == fit.lapse > 0.01


@pytest.mark.parametrize("model,link", [("logistic", "Logit"), ("cumnormal", "Probit")])
def test_zero_lapse_is_the_binomial_glm_of_statsmodels(model, link):
    fam = sm.families.Binomial(link=getattr(sm.families.links, link)())
    glm = sm.GLM(np.column_stack([HEAVIER, TOTAL - HEAVIER]), sm.add_constant(LEVELS), family=fam).fit(tol=1e-14)
    fit = fit_psychometric(LEVELS, HEAVIER, TOTAL, model=model, n_boot=0, lapse=0.0)
    b0, b1 = glm.params
    close([fit.intercept, fit.coef], [b0, b1], rtol=1e-7)
    close([fit.deviance, fit.log_likelihood], [glm.deviance, glm.llf], rtol=1e-9)
    close(fit.pse, -b0 / b1, rtol=1e-8)
    close(fit.p_deviance, stats.chi2.sf(glm.deviance, 5), rtol=1e-7)
    density = 0.25 if model == "logistic" else stats.norm.pdf(0)
    close(fit.slope, density * b1, rtol=1e-7)
    x75 = optimize.brentq(lambda v: fit.predict(v)[0] - 0.75, 0.0, 0.1, xtol=1e-15)
    close(fit.jnd, x75 - fit.pse, rtol=1e-8)


def test_profile_interval_is_where_the_likelihood_ratio_crosses_the_chi_square_cut():
    fit = fit_psychometric(LEVELS, HEAVIER, TOTAL, n_boot=0, lapse=0.0)
    (pse, log_s), nll = _scipy_ml("logistic", LEVELS, HEAVIER, TOTAL)
    for end in fit.pse_ci:
        # Profile: the best scale with the PSE held at the interval's end.
        prof = optimize.minimize_scalar(
            lambda ls: (
                -(
                    HEAVIER * np.log(special.expit((LEVELS - end) / np.exp(ls)))
                    + (TOTAL - HEAVIER) * np.log1p(-special.expit((LEVELS - end) / np.exp(ls)))
                ).sum()
            ),
            bounds=(log_s - 3, log_s + 3),
            method="bounded",
            options=dict(xatol=1e-12),
        )
        close(2 * (prof.fun - nll), stats.chi2.ppf(0.95, 1), rtol=1e-4)


def test_weibull_on_positive_levels():
    fit = fit_psychometric(LEVELS, HEAVIER, TOTAL, model="weibull", n_boot=0, lapse=0.0)
    assert fit.status == "ok"
    close(fit.predict(fit.pse), 0.5, rtol=1e-9)
    x25, x75 = (optimize.brentq(lambda v: fit.predict(v)[0] - q, 1e-4, 0.2, xtol=1e-15) for q in (0.25, 0.75))
    close(fit.jnd, (x75 - x25) / 2, rtol=1e-8)
    assert fit.pse_ci[0] < fit.pse < fit.pse_ci[1] and fit.jnd_ci[0] < fit.jnd < fit.jnd_ci[1]
    with pytest.raises(ValueError, match="positive levels"):
        fit_psychometric([0.0, 0.01], [1, 2], [5, 5], model="weibull")


def test_two_interval_percent_correct_uses_guess_one_half():
    delta = np.array([0.002, 0.004, 0.008, 0.016, 0.032])
    correct = np.array([11, 13, 16, 19, 20])
    fit = fit_psychometric(delta, correct, [20] * 5, model="weibull", guess=0.5, n_boot=0)
    assert fit.guess == 0.5 and 0.0 <= fit.lapse <= 0.1
    close(fit.predict(fit.pse), 0.5 + (0.5 - fit.lapse) / 2, rtol=1e-9)  # F = 1/2: the 75 %-correct point
    with pytest.raises(ValueError, match="leave guess at 0"):
        fit_psychometric(delta, correct, [20] * 5, guess=0.5, lapse="equal")


def test_lapses_do_not_bias_the_jnd_like_the_glm_does():
    """A 6 % lapse observer, many trials: the GLM's JND is inflated, the lapse fit's is not."""
    x = 0.05 + 0.01 * np.linspace(-3, 3, 9)
    p = 0.03 + 0.94 * special.expit(np.log(3) * (x - 0.05) / 0.01)
    n = np.full(9, 4000)
    k = np.round(p * n)
    glm = fit_psychometric(x, k, n, n_boot=0, lapse=0.0)
    fit = fit_psychometric(x, k, n, n_boot=0)
    assert glm.jnd > 1.15 * 0.01
    close([fit.pse, fit.jnd, fit.lapse], [0.05, 0.01, 0.03], rtol=0.02)


# ----------------------------------------------------------------------------- statuses


@pytest.mark.parametrize(
    "k,n,status",
    [
        ([5] * 7, [10] * 7, "flat"),  # 5 of 10 "heavier" at every level
        ([10, 9, 11, 10, 10, 11, 10], [20] * 7, "flat"),
        ([4, 5, 5, 5, 5, 6, 6], [10] * 7, "flat"),  # near-flat: once a PSE of -2e13 kg
        ([0] * 7, [20] * 7, "extrapolated"),  # every comparison lighter: the PSE lies above
        ([20] * 7, [20] * 7, "extrapolated"),
        ([0, 0, 0, 0, 20, 20, 20], [20] * 7, "separated"),
        ([0, 0, 0, 20, 19, 20, 20], [20] * 7, "separated"),
    ],
)
def test_degenerate_data_never_raise_nor_give_absurd_values(k, n, status):
    fit = fit_psychometric(LEVELS, k, n, n_boot=50)
    assert fit.status == status, fit.notes
    assert fit.notes
    for value in (fit.pse, fit.jnd, fit.weber, fit.slope, *(fit.pse_ci or ()), *(fit.jnd_ci or ())):
        assert value is None or (math.isfinite(value) and abs(value) < 1.0)
    if status in ("flat", "extrapolated"):
        assert fit.pse is None and fit.jnd is None and fit.slope is None
    if status == "separated":
        assert fit.jnd is None and fit.slope is None  # never a slope of -inf
        assert fit.pse in (0.045, 0.035)
        assert fit.pse_ci[0] < fit.pse < fit.pse_ci[1] and fit.jnd_ci[0] is None


def test_extrapolated_keeps_a_pse_when_the_trend_locates_it():
    far = fit_psychometric(LEVELS, [0, 1, 1, 2, 3, 3, 4], TOTAL, n_boot=0, lapse=0.0)
    assert far.status == "extrapolated" and far.extrapolated and far.pse > LEVELS.max()
    assert far.pse_ci[0] > LEVELS.max() - 0.02


def test_weber_fraction():
    fit = fit_psychometric(LEVELS, HEAVIER, TOTAL, n_boot=0)
    close(fit.weber, fit.jnd / fit.pse, rtol=1e-12)
    assert fit.as_dict()["n_trials"] == 140


# ----------------------------------------------------------------------------- goodness of fit


def test_deviance_bootstrap_p_is_reproducible_and_near_the_chi_square_for_a_good_fit():
    a = fit_psychometric(LEVELS, HEAVIER, TOTAL, n_boot=300, seed=7)
    b = fit_psychometric(LEVELS, HEAVIER, TOTAL, n_boot=300, seed=7)
    assert a.p_deviance_boot == b.p_deviance_boot and a.n_boot == 300
    assert a.n_boot_failed <= 3
    bad = fit_psychometric(LEVELS, [1, 12, 2, 15, 3, 18, 19], TOTAL, n_boot=300, seed=7)
    assert bad.p_deviance_boot < 0.01 and bad.p_deviance < 0.01
    assert fit_psychometric(LEVELS, HEAVIER, TOTAL, n_boot=0).p_deviance_boot is None


def test_two_levels_have_no_deviance_test():
    fit = fit_psychometric([0.02, 0.06], [4, 15], [20, 20], n_boot=0, lapse=0.0)
    assert fit.df == 0 and fit.p_deviance is None
    close(fit.predict([0.02, 0.06]), [0.2, 0.75], rtol=1e-7)


# ----------------------------------------------------------------------------- coverage


def _coverage(true_lapse: float, n: int, seed: int, B: int = 1000) -> tuple[float, float]:
    """Coverage of the default 95 % intervals over B simulated observers' datasets.

    Yes/no observer, logistic, PSE 0.05 kg, JND 0.01 kg (Weber 0.2), 7 levels at
    PSE +- 3 JND, ``n`` trials each; lapses are random answers (half "heavier"), the
    model fitted is the default (lapse = guess, free in [0, 0.1]). An interval open
    on one side (None) extends to the parameter's bound.
    """
    pse, jnd = 0.05, 0.01
    x = pse + jnd * np.linspace(-3, 3, 7)
    p = true_lapse / 2 + (1 - true_lapse) * special.expit(np.log(3) * (x - pse) / jnd)
    k = np.random.default_rng(seed).binomial(n, p, size=(B, x.size)).astype(float)
    spec = psy._make_spec(x, np.full(x.size, float(n)), "logistic", 0.0, "equal", 0.1)
    res = psy._fit_many(spec, k)
    lo = {key: np.nan_to_num(res[key], nan=-np.inf) for key in ("pse_lo", "jnd_lo")}
    hi = {key: np.nan_to_num(res[key], nan=np.inf) for key in ("pse_hi", "jnd_hi")}
    cover_pse = np.mean((lo["pse_lo"] <= pse) & (pse <= hi["pse_hi"]))
    cover_jnd = np.mean((lo["jnd_lo"] <= jnd) & (jnd <= hi["jnd_hi"]))
    return float(cover_pse), float(cover_jnd)


@pytest.mark.parametrize("true_lapse", [0.0, 0.04])
def test_profile_intervals_cover_93_to_97_percent(true_lapse, capsys):
    """1000 datasets of 7 levels x 40 trials each, with and without lapses."""
    cover_pse, cover_jnd = _coverage(true_lapse, n=40, seed=11)
    with capsys.disabled():
        print(f"\ncoverage of 95 % profile intervals, lapse {true_lapse}: PSE {cover_pse:.3f}, JND {cover_jnd:.3f}")
    assert 0.93 <= cover_pse <= 0.97
    assert 0.93 <= cover_jnd <= 0.97


# ----------------------------------------------------------------------------- psignifit 4

SHARED = {
    "seven-levels": ([0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.07], [1, 3, 6, 11, 15, 18, 19], [20] * 7),
    "forty-each": ([0.02, 0.03, 0.04, 0.05, 0.06, 0.07, 0.08], [2, 5, 12, 21, 30, 36, 38], [40] * 7),
    "nine-levels": (
        [0.005, 0.01, 0.015, 0.02, 0.025, 0.03, 0.035, 0.04, 0.045],
        [1, 3, 4, 9, 14, 19, 24, 27, 28],
        [30] * 9,
    ),
}


@pytest.mark.parametrize("name", sorted(SHARED))
@pytest.mark.parametrize("model,sigmoid", [("logistic", "logistic"), ("cumnormal", "norm")])
def test_agrees_with_psignifit4(name, model, sigmoid):
    """Within the wider of 5 % or a quarter of our interval's width, for PSE and JND.

    psignifit 4 (equal asymptotes, no overdispersion) reports the MAP under its default
    priors; its width spans F = 0.05 to 0.95, so JND = width (q75 - q50) / (q95 - q05).
    """
    import psignifit  # here, not at the top: only this test needs it, a second of import a process

    x, k, n = SHARED[name]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = psignifit.psignifit(
            np.column_stack([x, k, n]).astype(float),
            sigmoid=sigmoid,
            experiment_type="equal asymptote",
            fixed_parameters={"eta": 0.0},
            verbose=False,
        )
    est = ref.parameter_estimate_MAP
    quantile = special.logit if model == "logistic" else special.ndtri
    ref_jnd = est["width"] * quantile(0.75) / (quantile(0.95) - quantile(0.05))
    fit = fit_psychometric(x, k, n, model=model, n_boot=0)
    for ours, theirs, interval in ((fit.pse, est["threshold"], fit.pse_ci), (fit.jnd, ref_jnd, fit.jnd_ci)):
        tolerance = max(0.05 * abs(theirs), 0.25 * (interval[1] - interval[0]))
        assert abs(ours - theirs) <= tolerance, (ours, theirs, tolerance)


# ----------------------------------------------------------------------------- pooling


def test_pool_trials_of_a_track():
    levels = [0.05, 0.045, 0.04, 0.045, 0.04 + 1e-15, 0.035]
    answers = [1, 1, 0, 1, 0, 0]
    x, k, n = pool_trials(levels, answers)
    close(x, [0.035, 0.04, 0.045, 0.05])
    assert k.tolist() == [0, 0, 2, 1] and n.tolist() == [1, 2, 2, 1]
    with pytest.raises(ValueError, match="0/1"):
        pool_trials([0.1], [2])


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(n_heavier=[1, 2, 30]), "0..n_total"),
        (dict(n_heavier=[1, 2.5, 3]), "whole numbers"),
        (dict(levels=[0.1, 0.1, 0.1]), "2 distinct"),
        (dict(model="probit"), "model"),
        (dict(ci=1.5), "ci"),
        (dict(n_total=[10, 10]), "equal length"),
        (dict(lapse="sometimes"), "lapse"),
        (dict(lapse=1.2), "lapse"),
        (dict(guess=1.0), "guess"),
        (dict(lapse_max=0.7), "lapse_max"),
    ],
)
def test_bad_input(kwargs, match):
    args = dict(levels=[0.01, 0.02, 0.03], n_heavier=[1, 2, 3], n_total=[10, 10, 10], n_boot=0)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        fit_psychometric(**args)


def test_a_step_on_a_level_with_mixed_answers_puts_the_pse_on_that_level():
    # All "lighter" below 3, all "heavier" above, half and half at 3: the fitted step sits
    # on 3 (P = 1/2 there), not in the middle of a gap; its interval holds it.
    fit = fit_psychometric([1, 2, 3, 4, 5], [0, 0, 2, 5, 5], [5, 5, 4, 5, 5], n_boot=0)
    assert fit.status == "separated" and fit.pse == 3.0
    assert fit.pse_ci[0] < fit.pse < fit.pse_ci[1]
    gap = fit_psychometric([1, 2, 3, 4], [0, 0, 5, 5], [5, 5, 5, 5], n_boot=0)
    assert gap.status == "separated" and gap.pse == 2.5
