"""The confirmation test of an optimized assist: recommended − fixed over subjects.

References: scipy.stats.ttest_rel and scipy.stats.wilcoxon (1e-8 relative), pingouin's
paired ttest for d_z's interval (its CI is rounded to 2 decimals: 5e-3 absolute); the
false-positive rate of both tests by a seeded simulation.
"""

from __future__ import annotations

import math

import numpy as np
import pingouin as pg
import pytest
from scipy import stats

from app.analysis import confirmation_test, format_paired, paired_comparison

from .conftest import close


def arms(seed: int, n: int, effect: float = 0.1):
    rng = np.random.default_rng(seed)
    fixed = rng.uniform(0.3, 0.7, n)
    return fixed + effect + rng.normal(0, 0.08, n), fixed


def test_paired_comparison_matches_scipy():
    rec, fix = arms(3, 12)
    r = paired_comparison(rec, fix, ci=0.9)
    t = stats.ttest_rel(rec, fix)
    w = stats.wilcoxon(rec - fix, correction=True)
    close([r.t, r.p, r.w, r.p_wilcoxon], [t.statistic, t.pvalue, w.statistic, w.pvalue])
    d = rec - fix
    close([r.mean_diff, r.sd_diff, r.dz], [d.mean(), d.std(ddof=1), d.mean() / d.std(ddof=1)])
    assert r.n == 12 and r.df == 11
    half = stats.t.ppf(0.95, 11) * d.std(ddof=1) / math.sqrt(12)
    close(r.diff_ci, [d.mean() - half, d.mean() + half])


def test_intervals_match_pingouin_and_the_noncentral_t():
    rec, fix = arms(5, 15, effect=0.03)
    r = paired_comparison(rec, fix)
    ref = pg.ttest(rec, fix, paired=True)
    close(r.diff_ci, ref["CI95"].iloc[0], atol=5e-3)  # pingouin rounds its CI to 2 decimals
    # the observed t is the 97.5 % / 2.5 % quantile of the noncentral t at the d_z bounds
    root = math.sqrt(15)
    close(stats.nct.sf(r.t, 14, r.dz_ci[0] * root), 0.025, rtol=1e-6)
    close(stats.nct.cdf(r.t, 14, r.dz_ci[1] * root), 0.025, rtol=1e-6)


def test_ties_and_zeros_match_scipys_exact_permutation():
    rec = np.array([0.6, 0.5, 0.7, 0.5, 0.8, 0.55])
    fix = np.array([0.5, 0.5, 0.6, 0.4, 0.6, 0.45])
    r = paired_comparison(rec, fix)
    w = stats.wilcoxon(rec - fix, correction=True)
    close([r.w, r.p_wilcoxon], [w.statistic, w.pvalue])


def test_false_positive_rate_is_nominal():
    # 2000 seeded cohorts of 10 without an effect: each test rejects ~5 % (binomial SE 0.5 %).
    rng = np.random.default_rng(11)
    rejects_t = rejects_w = 0
    runs = 2000
    for _ in range(runs):
        fix = rng.uniform(0.2, 0.8, 10)
        rec = fix + rng.normal(0, 0.1, 10)
        r = paired_comparison(rec, fix)
        rejects_t += r.p < 0.05
        rejects_w += r.p_wilcoxon < 0.05
    assert abs(rejects_t / runs - 0.05) < 0.015
    assert abs(rejects_w / runs - 0.05) < 0.015


def test_one_pair_gives_no_test_and_says_so():
    r = paired_comparison([0.8], [0.5])
    assert r.n == 1 and r.mean_diff == pytest.approx(0.3)
    assert r.t is None and r.p is None and r.dz is None and r.w is None and r.p_wilcoxon is None
    assert "at least 2" in r.notes[0]


def test_constant_differences_give_no_t_but_a_signed_rank_test():
    r = paired_comparison([0.7, 0.8, 0.9], [0.6, 0.7, 0.8])
    assert r.t is None and r.p is None and r.dz is None and r.dz_ci is None
    assert r.w == 0.0 and r.p_wilcoxon == pytest.approx(stats.wilcoxon([0.1, 0.1, 0.1]).pvalue)
    assert "no spread" in r.notes[0]


def test_equal_arms_give_nothing_infinite():
    r = paired_comparison([0.5, 0.6], [0.5, 0.6])
    values = [v for v in r.as_dict().values() if isinstance(v, float)]
    assert all(math.isfinite(v) for v in values)
    assert r.t is None and r.w is None and len(r.notes) == 2


def test_confirmation_test_averages_per_subject_and_drops_a_missing_arm():
    rows = [
        {"subject": "S1", "arm": "recommended", "v": 0.8},
        {"subject": "S1", "arm": "recommended", "v": 0.6},
        {"subject": "S1", "arm": "fixed", "v": 0.5},
        {"subject": "S2", "arm": "recommended", "v": 0.9},
        {"subject": "S2", "arm": "fixed", "v": 0.4},
        {"subject": "S2", "arm": "fixed", "v": None},
        {"subject": "S3", "arm": "fixed", "v": 0.4},
        {"subject": "S4", "arm": "recommended", "v": 0.5},
        {"subject": "S4", "arm": "fixed", "v": 0.45},
    ]
    res = confirmation_test(rows, "v")
    s1 = res.subjects[0]
    assert s1 == {"subject": "S1", "recommended": pytest.approx(0.7), "fixed": 0.5, "n_recommended": 2, "n_fixed": 1}
    assert res.test.n == 3
    ref = stats.ttest_rel([0.7, 0.9, 0.5], [0.5, 0.4, 0.45])
    close([res.test.t, res.test.p], [ref.statistic, ref.pvalue])
    assert any("S3" in n for n in res.notes) and any("1 trial(s)" in n for n in res.notes)


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="arm"):
        confirmation_test([{"subject": "S1", "arm": "best", "v": 1.0}], "v")
    with pytest.raises(ValueError, match="equal length"):
        paired_comparison([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="finite"):
        paired_comparison([1.0, float("inf")], [1.0, 2.0])


def test_apa_text_names_what_was_not_computed():
    assert format_paired(paired_comparison([0.8], [0.5]).as_dict()) == "no t test (n = 1)"
    text = format_paired(paired_comparison([0.7, 0.8, 0.9], [0.6, 0.7, 0.8]).as_dict())
    assert text == "no t test (n = 3); Wilcoxon W = 0, p = .250"
    rec, fix = arms(3, 12)
    text = format_paired(paired_comparison(rec, fix).as_dict())
    assert text.startswith("t(11) = ") and ", d_z = " in text and "95 % CI [" in text and "; Wilcoxon W = " in text
