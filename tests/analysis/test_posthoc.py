"""Post hoc: paired t tests with Holm and BH, d_z and partial eta squared intervals.

References: pingouin.pairwise_tests and scipy.stats.ttest_rel for the tests (1e-8
relative); scipy.stats.nct (boost, not the cdflib routine the code inverts) for the d_z
interval; statsmodels.stats.oneway.confint_noncentrality for the noncentral F; and
coverage of both intervals over seeded simulations (stated tolerances).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pingouin as pg
import pytest
from scipy import stats
from statsmodels.stats import oneway

from app.analysis import (
    NP2_CI_LEVEL,
    anova,
    dz_confint,
    pairwise_ttests,
    partial_eta_squared_ci,
)

from .conftest import close


def sizes_data(seed: int = 1, n: int = 10) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    rows = []
    for s in range(n):
        base = rng.normal()
        for j, level in enumerate(["large", "medium", "small"]):
            rows.append({"subject": f"S{s:02d}", "size": level, "kg": 5 + base + 0.3 * j + rng.normal(0, 0.5)})
    return pd.DataFrame(rows)


@pytest.mark.parametrize(("ours", "theirs"), [("holm", "holm"), ("bh", "fdr_bh")])
def test_pairwise_ttests_match_pingouin(ours, theirs):
    df = sizes_data()
    res = pairwise_ttests(df, "kg", "size", "subject", p_adjust=ours)
    ref = pg.pairwise_tests(data=df, dv="kg", within="size", subject="subject", padjust=theirs)
    assert [(r["a"], r["b"]) for r in res.rows] == list(zip(ref["A"], ref["B"]))
    close([r["t"] for r in res.rows], ref["T"].to_numpy())
    close([r["p"] for r in res.rows], ref["p_unc"].to_numpy())
    close([r["p_adj"] for r in res.rows], ref["p_corr"].to_numpy())
    assert [r["df"] for r in res.rows] == list(ref["dof"].astype(int))


def test_pairwise_ttests_match_scipy_and_the_definitions():
    df = sizes_data(seed=7)
    wide = df.pivot(index="subject", columns="size", values="kg")
    res = pairwise_ttests(df, "kg", "size", "subject", ci=0.9)
    for r in res.rows:
        a, b = wide[r["a"]].to_numpy(), wide[r["b"]].to_numpy()
        ref = stats.ttest_rel(a, b)
        close([r["t"], r["p"]], [ref.statistic, ref.pvalue])
        d = a - b
        close(r["dz"], d.mean() / d.std(ddof=1))
        lo, hi = stats.ttest_1samp(d, 0).confidence_interval(0.9)
        close(r["diff_ci"], [lo, hi])
    ps = [r["p"] for r in res.rows]
    order = np.argsort(ps)
    holm = np.minimum(1, np.maximum.accumulate(np.sort(ps) * (3 - np.arange(3))))
    close(np.array([r["p_holm"] for r in res.rows])[order], holm)


def test_dz_interval_inverts_the_noncentral_t():
    # The code inverts cdflib's noncentral t (scipy.special.nctdtrinc); check the bounds
    # with boost's (scipy.stats.nct): the observed t is their 97.5 % and 2.5 % point, to
    # 1e-6 in probability (the two libraries differ by up to 8e-8 here).
    for t, n in [(2.5, 20), (-1.2, 8), (0.0, 12), (6.0, 10)]:
        lo, hi = dz_confint(t, n, 0.95)
        assert lo < t / np.sqrt(n) < hi
        close(stats.nct.cdf(t, n - 1, lo * np.sqrt(n)), 0.975, rtol=0, atol=1e-6)
        close(stats.nct.cdf(t, n - 1, hi * np.sqrt(n)), 0.025, rtol=0, atol=1e-6)
    lo, hi = dz_confint(0.0, 12)
    close(lo, -hi)  # symmetric at t = 0


def test_dz_interval_covers():
    # 400 normal samples of 10 differences, true d_z = 0.5: the interval is exact for
    # normal data, so coverage should be 95 % (binomial SD 1.1 %: accept 92-98 %).
    rng = np.random.default_rng(20240611)
    hits = 0
    for _ in range(400):
        d = rng.normal(0.5, 1.0, size=10)
        t = d.mean() / (d.std(ddof=1) / np.sqrt(10))
        lo, hi = dz_confint(t, 10)
        hits += lo <= 0.5 <= hi
    print(f"d_z 95 % interval coverage: {hits / 4:.1f} %")
    assert 0.92 <= hits / 400 <= 0.98


def test_partial_eta_squared_interval_matches_statsmodels():
    for F, df1, df2, ci in [(4.0, 2, 18, 0.90), (12.5, 1, 9, 0.95), (3.1, 9, 18, 0.90), (25.0, 3, 60, 0.99)]:
        lam = oneway.confint_noncentrality(F, (df1, df2), alpha=1 - ci)
        n = df1 + df2 + 1
        close(partial_eta_squared_ci(F, df1, df2, ci), lam / (lam + n), rtol=1e-8)


def test_partial_eta_squared_lower_bound_is_zero_when_f_is_not_significant():
    # Steiger 2004: the 90 % interval excludes 0 exactly when the .05 F test rejects.
    for F in (0.2, 1.0, 2.5, 3.5, 3.6, 5.0):
        p = stats.f.sf(F, 2, 18)
        lo, hi = partial_eta_squared_ci(F, 2, 18, 0.90)
        assert (lo > 0) == (p < 0.05), (F, p, lo)
        assert 0 <= lo <= hi < 1
    assert partial_eta_squared_ci(0.001, 2, 18, 0.90) == (0.0, 0.0)  # F below even its 5 % point
    assert partial_eta_squared_ci(float("nan"), 2, 18) is None


def test_partial_eta_squared_interval_covers():
    # One-way between design, 3 groups of 8, population eta squared 0.15; 1000 seeded
    # datasets: the 90 % interval should cover 90 % (binomial SD 0.95 %: accept 87-93 %).
    rng = np.random.default_rng(11)
    k, m = 3, 8
    means = np.array([-1.0, 0.0, 1.0])
    f2 = 0.15 / 0.85
    means *= np.sqrt(f2 / np.mean(means**2))  # sigma 1, Cohen's f^2 = eta2 / (1 - eta2)
    eta2 = np.mean(means**2) / (np.mean(means**2) + 1.0)
    hits = 0
    for _ in range(1000):
        y = means[:, None] + rng.normal(size=(k, m))
        ss_b = m * ((y.mean(axis=1) - y.mean()) ** 2).sum()
        ss_w = ((y - y.mean(axis=1, keepdims=True)) ** 2).sum()
        F = (ss_b / (k - 1)) / (ss_w / (k * m - k))
        lo, hi = partial_eta_squared_ci(F, k - 1, k * m - k, 0.90)
        hits += lo <= eta2 <= hi
    print(f"eta2p 90 % interval coverage: {hits / 10:.1f} %")
    assert 0.87 <= hits / 1000 <= 0.93


def test_anova_rows_carry_the_eta_squared_interval():
    df = sizes_data(seed=3)
    res = anova(df, dv="kg", within="size", subject="subject")
    row = res.row("size")
    expected = partial_eta_squared_ci(row["F"], row["df"], row["df_error"], NP2_CI_LEVEL)
    assert (row["np2_ci_low"], row["np2_ci_high"]) == expected
    assert row["np2_ci_low"] <= row["np2"] <= row["np2_ci_high"]
    between = anova(df, dv="kg", between="size")
    assert between.row("size")["np2_ci_high"] is not None and between.row("Residual")["np2_ci_low"] is None


def test_anova_without_error_variance_has_no_interval():
    data = {"subject": [s for s in range(6) for _ in range(3)], "size": ["a", "b", "c"] * 6, "kg": [1.0, 2.0, 3.0] * 6}
    row = anova(data, dv="kg", within="size", subject="subject").row("size")
    assert row["F"] is None and row["np2_ci_low"] is None and row["np2_ci_high"] is None


def test_constant_differences_give_no_test():
    data = {"subject": [1, 1, 2, 2, 3, 3], "size": ["L", "S"] * 3, "kg": [5.0, 4.0, 6.0, 5.0, 7.0, 6.0]}
    res = pairwise_ttests(data, "kg", "size", "subject")
    (row,) = res.rows
    assert row["mean_diff"] == 1.0 and row["t"] is None and row["p"] is None and row["dz"] is None
    assert row["p_holm"] is None and "no spread" in res.notes[0]


def test_bad_arguments_are_refused():
    data = sizes_data()
    with pytest.raises(ValueError, match="p_adjust"):
        pairwise_ttests(data, "kg", "size", "subject", p_adjust="sidak")
    with pytest.raises(ValueError, match="ci must lie"):
        pairwise_ttests(data, "kg", "size", "subject", ci=95)
    with pytest.raises(ValueError, match="df1 and df2"):
        partial_eta_squared_ci(2.0, 0, 10)
