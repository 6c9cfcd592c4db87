"""Friedman, Kendall's W, pairwise Wilcoxon and Holm against scipy, pingouin, statsmodels."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pingouin as pg
import pytest
from scipy import stats
from statsmodels.stats.multitest import multipletests

from app.analysis import adjust_pvalues, friedman, pairwise_wilcoxon, signed_rank_test

from .conftest import close


def _ratings(n=10, k=4, seed=0):
    """7-point ratings (many ties) of n subjects on k conditions, long format."""
    rng = np.random.default_rng(seed)
    shift = np.arange(k) * 0.6
    scores = np.clip(np.round(rng.normal(shift, 1.3, size=(n, k))), -3, 3)
    rows = [dict(subject=s, condition=f"c{j}", score=scores[s, j]) for s in range(n) for j in range(k)]
    return pd.DataFrame(rows), scores


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_friedman_matches_scipy_and_pingouin(seed):
    df, scores = _ratings(seed=seed)
    res = friedman(df, dv="score", within="condition", subject="subject")
    ref = stats.friedmanchisquare(*scores.T)
    close([res.chi2, res.p], [ref.statistic, ref.pvalue])
    assert (res.df, res.n, res.k) == (3, 10, 4)
    pg_ref = pg.friedman(df, dv="score", within="condition", subject="subject")
    close(res.kendall_w, pg_ref["W"].iloc[0])
    close(res.chi2, pg_ref["Q"].iloc[0])


def test_friedman_on_pingouin_dataset(pg_dataset):
    df = pg_dataset("pairwise_tests")
    res = friedman(df, dv="Scores", within="Drug", subject="Subject")
    ref = pg.friedman(df, dv="Scores", within="Drug", subject="Subject")
    close([res.chi2, res.p, res.kendall_w], [ref["Q"].iloc[0], ref["p_unc"].iloc[0], ref["W"].iloc[0]])


def test_friedman_drops_incomplete_subjects_with_a_note():
    df, scores = _ratings()
    df = df[~((df.subject == 3) & (df.condition == "c2"))]
    res = friedman(df.to_dict("records"), dv="score", within="condition", subject="subject")
    ref = stats.friedmanchisquare(*np.delete(scores, 3, axis=0).T)
    close(res.chi2, ref.statistic)
    assert res.n == 9 and any("3 (missing c2)" in n for n in res.notes)


def test_pairwise_wilcoxon_matches_pingouin():
    # 16 subjects with ties: the normal approximation with continuity correction.
    df, _ = _ratings(n=16, seed=4)
    res = pairwise_wilcoxon(df, dv="score", within="condition", subject="subject")
    ref = pg.pairwise_tests(df, dv="score", within="condition", subject="subject", parametric=False, padjust="holm")
    assert len(res.rows) == len(ref) == 6
    for row, (_, r) in zip(res.rows, ref.iterrows()):
        assert (row["a"], row["b"]) == (r["A"], r["B"])
        close([row["w"], row["p"], row["p_adj"]], [r["W_val"], r["p_unc"], r["p_corr"]])
        x = df[df.condition == row["a"]].sort_values("subject").score.to_numpy()
        y = df[df.condition == row["b"]].sort_values("subject").score.to_numpy()
        close(row["rbc"], pg.wilcoxon(x, y)["RBC"].iloc[0])


def test_pairwise_on_pingouin_dataset(pg_dataset):
    # 11 subjects with ties: scipy's (and so pingouin's) exhaustive permutation p.
    df = pg_dataset("pairwise_tests")
    res = pairwise_wilcoxon(df, dv="Scores", within="Drug", subject="Subject")
    ref = pg.pairwise_tests(df, dv="Scores", within="Drug", subject="Subject", parametric=False, padjust="holm")
    for row, (_, r) in zip(res.rows, ref.iterrows()):
        close([row["w"], row["p"], row["p_adj"]], [r["W_val"], r["p_unc"], r["p_corr"]])


@pytest.mark.parametrize("seed", range(6))
def test_signed_rank_exact_with_ties_matches_scipy_permutation(seed):
    # Ties and zeros with n <= 13: scipy runs an exhaustive permutation test; ours counts
    # the same null distribution exactly. n = 8 keeps scipy's side of the test fast.
    d = np.random.default_rng(seed).integers(-3, 4, size=8).astype(float)
    d[0] = 1.0  # at least one nonzero difference
    ref = stats.wilcoxon(d, correction=True)
    w, p = signed_rank_test(d)
    close([w, p], [ref.statistic, ref.pvalue])


def test_holm_matches_statsmodels():
    p = [0.01, 0.04, 0.03, 0.2, 0.0001, 0.04]
    close(adjust_pvalues(p, "holm"), multipletests(p, method="holm")[1])
    close(adjust_pvalues(p, "bonferroni"), multipletests(p, method="bonferroni")[1])
    assert adjust_pvalues(p, None) == p
    with pytest.raises(ValueError, match="p_adjust"):
        adjust_pvalues(p, "fdr")


def test_one_within_factor_only():
    df, _ = _ratings()
    with pytest.raises(ValueError, match="one within factor"):
        friedman(df, dv="score", within=["condition", "subject"], subject="subject")
