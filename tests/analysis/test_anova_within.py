"""Repeated-measures and mixed ANOVA against pingouin, statsmodels and direct computations.

Reference values: pingouin.rm_anova / mixed_anova / epsilon (one and two within factors),
statsmodels AnovaRM and OLS anova_lm, and a direct sphericity computation written here
with an independent contrast basis. Tolerance 1e-8 relative throughout.
"""

from __future__ import annotations

import itertools

import numpy as np
import pandas as pd
import pingouin as pg
import pytest
import statsmodels.formula.api as smf
from scipy import stats
from statsmodels.stats.anova import AnovaRM, anova_lm

from app.analysis import anova

from .conftest import close, rm_data


def _close_or_missing(ours, theirs):
    if theirs is None or (isinstance(theirs, float) and np.isnan(theirs)):
        assert ours is None
    else:
        close(ours, theirs)


# ----------------------------------------------------------------- randomized block


def test_randomized_block_matches_ols_two_way(pg_dataset):
    # The chapter's size x subject design: 10 subjects, 3 box sizes, one value per cell.
    df = rm_data(10, (3,), seed=3, names=["size"], heteroscedastic=False)
    res = anova(df, dv="y", within=["size"], subject="subject")
    assert res.sources == ["size", "subject"]
    table = anova_lm(smf.ols("y ~ C(size) + C(subject)", df).fit(), typ=2)
    size, subject = res.row("size"), res.row("subject")
    assert (size["df"], size["df_error"]) == (2, 18)
    assert (subject["df"], subject["df_error"]) == (9, 18)
    for row, term in ((size, "C(size)"), (subject, "C(subject)")):
        close(row["ss"], table.loc[term, "sum_sq"])
        close(row["F"], table.loc[term, "F"])
        close(row["p"], table.loc[term, "PR(>F)"])
    close(size["ss_error"], table.loc["Residual", "sum_sq"])


# ----------------------------------------------------------------- one within factor


def test_one_way_rm_with_epsilon_below_one(pg_dataset):
    wide = pg_dataset("rm_anova_wide")
    df = wide.reset_index(names="subject").melt(id_vars="subject", var_name="time", value_name="score")
    res = anova(df, dv="score", within="time", subject="subject")
    row = res.row("time")
    ref = pg.rm_anova(
        df, dv="score", within="time", subject="subject", correction=True, detailed=True, effsize="ng2"
    ).iloc[0]
    assert row["eps_gg"] < 1
    close(row["ss"], ref["SS"])
    close([row["F"], row["p"], row["p_gg"], row["ges"]], [ref["F"], ref["p_unc"], ref["p_GG_corr"], ref["ng2"]])
    close([row["eps_gg"], row["mauchly_w"], row["p_mauchly"]], [ref["eps"], ref["W_spher"], ref["p_spher"]])
    hf = pg.epsilon(df, dv="score", within="time", subject="subject", correction="hf")
    close(row["eps_hf"], hf)
    close(row["p_hf"], stats.f.sf(row["F"], row["df"] * hf, row["df_error"] * hf))
    np2 = pg.rm_anova(df, dv="score", within="time", subject="subject", effsize="np2")
    close(row["np2"], np2["np2"].iloc[0])


def test_trials_are_averaged_and_incomplete_subjects_dropped(pg_dataset):
    wide = pg_dataset("rm_anova_wide")
    df = wide.reset_index(names="subject").melt(id_vars="subject", var_name="time", value_name="score")
    reference = anova(df, dv="score", within="time", subject="subject")
    # Two trials per cell at +/- 0.5 around the value average back to it ...
    trials = pd.concat([df.assign(score=df.score + 0.5), df.assign(score=df.score - 0.5)])
    # ... and a 13th subject missing a cell is dropped, named in the notes.
    extra = pd.DataFrame({"subject": [99, 99], "time": ["Before", "1 week"], "score": [1.0, 2.0]})
    res = anova(pd.concat([trials, extra]), dv="score", within="time", subject="subject")
    for key in ("ss", "F", "p", "eps_gg", "eps_hf", "mauchly_w", "p_mauchly"):
        close(res.row("time")[key], reference.row("time")[key])
    # The dataset itself has missing values: 3 subjects drop there, and subject 99 here.
    assert reference.n_subjects == res.n_subjects == 9
    assert any("Dropped 3 subject(s)" in n for n in reference.notes)
    assert any("Averaged" in n for n in res.notes)
    dropped = [n for n in res.notes if "Dropped 4 subject(s)" in n]
    assert dropped and "99 (missing 2 week, 3 week)" in dropped[0]


# ----------------------------------------------------------------- two within factors


def _hf(df, dv, within, subject):
    return pg.epsilon(df, dv=dv, within=within, subject=subject, correction="hf")


@pytest.mark.parametrize("case", ["rm_anova2", "synthetic"])
def test_two_way_rm_matches_pingouin(pg_dataset, case):
    if case == "rm_anova2":
        df, dv, subject = pg_dataset("rm_anova2"), "Performance", "Subject"
        within = ["Time", "Metric"]
    else:
        df, dv, within, subject = rm_data(12, (3, 4), seed=7), "y", ["f0", "f1"], "subject"
    res = anova(df, dv=dv, within=within, subject=subject)
    ref = pg.rm_anova(df, dv=dv, within=within, subject=subject, effsize="ng2")
    ref_np2 = pg.rm_anova(df, dv=dv, within=within, subject=subject, effsize="np2")
    assert res.sources == [within[0], within[1], f"{within[0]} * {within[1]}", subject]
    for i, (row, (_, r)) in enumerate(zip(res.rows, ref.iterrows())):
        assert row["source"] == r["Source"]
        assert (row["df"], row["df_error"]) == (r["ddof1"], r["ddof2"])
        close(
            [row["ss"], row["ms"], row["F"], row["p"], row["p_gg"], row["ges"], row["eps_gg"]],
            [r["SS"], r["MS"], r["F"], r["p_unc"], r["p_GG_corr"], r["ng2"], r["eps"]],
        )
        close(row["np2"], ref_np2["np2"].iloc[i])
        _close_or_missing(row["mauchly_w"], r["W_spher"])
        if row["mauchly_w"] is not None:
            close(row["p_mauchly"], r["p_spher"])
        effect = within if i == 2 else within[i]
        close(row["eps_hf"], _hf(df, dv, effect, subject))
    if case == "synthetic":
        assert min(r["eps_gg"] for r in res.rows[:3]) < 1


# ----------------------------------------------------------------- three within factors


def _qr_contrasts(k):
    # A different orthonormal basis from the library's Helmert contrasts.
    q, _ = np.linalg.qr(np.column_stack([np.ones(k), np.eye(k)[:, :-1]]))
    return q[:, 1:]


def _direct_sphericity(wide: np.ndarray, shape, effect):
    """GG, HF and Mauchly (W, p as R mauchly.test) of one effect, from first principles."""
    C = np.ones((1, 1))
    for j, k in enumerate(shape):
        C = np.kron(C, _qr_contrasts(k) if j in effect else np.ones((k, 1)) / k)
    S = np.cov(wide, rowvar=False)
    M = C.T @ S @ C
    n, d, p = wide.shape[0], M.shape[0], wide.shape[1]
    if d == 1:
        return 1.0, 1.0, None, None
    gg = np.trace(M) ** 2 / (d * np.trace(M @ M))
    hf = min((n * d * gg - 2) / (d * (n - 1 - d * gg)), 1.0)
    w = np.linalg.det(M) / (np.trace(M) / d) ** d
    df_res = n - 1
    rho = 1 - (2 * d**2 + d + 2) / (6 * d * df_res)
    w2 = (d + 2) * (d - 1) * (d - 2) * (2 * d**3 + 6 * d**2 + 3 * p + 2) / (288 * (df_res * d * rho) ** 2)
    z = -df_res * rho * np.log(w)
    q = d * (d + 1) / 2 - 1
    p_w = stats.chi2.sf(z, q) + w2 * (stats.chi2.sf(z, q + 4) - stats.chi2.sf(z, q))
    return gg, hf, w, p_w


def test_three_way_rm_matches_anovarm_and_direct_sphericity():
    names = ["m1", "m2", "size"]
    shape = (2, 3, 4)
    df = rm_data(12, shape, seed=11, names=names)
    res = anova(df, dv="y", within=names, subject="subject")
    ref = AnovaRM(df, "y", "subject", within=names).fit().anova_table
    wide = df.pivot_table(index="subject", columns=names, values="y").to_numpy()
    effects = [e for r in (1, 2, 3) for e in itertools.combinations(range(3), r)]
    assert res.sources == [" * ".join(names[j] for j in e) for e in effects] + ["subject"]
    for effect, (term, r) in zip(effects, ref.iterrows()):
        row = res.row(" * ".join(names[j] for j in effect))
        assert term == ":".join(names[j] for j in effect)
        assert (row["df"], row["df_error"]) == (r["Num DF"], r["Den DF"])
        close([row["F"], row["p"]], [r["F Value"], r["Pr > F"]])
        gg, hf, w, p_w = _direct_sphericity(wide, shape, effect)
        close([row["eps_gg"], row["eps_hf"]], [gg, hf])
        _close_or_missing(row["mauchly_w"], w)
        _close_or_missing(row["p_mauchly"], p_w)
        close(row["p_gg"], stats.f.sf(row["F"], row["df"] * gg, row["df_error"] * gg))
    assert any(r["eps_gg"] is not None and r["eps_gg"] < 1 for r in res.rows)
    # The decomposition is complete: effects + errors + subjects = total SS.
    total = float(((df.y - df.y.mean()) ** 2).sum())
    parts = sum(r["ss"] + (r["ss_error"] if r["source"] != "subject" else 0) for r in res.rows)
    close(parts, total)


# ----------------------------------------------------------------- mixed designs


@pytest.mark.parametrize("name", ["mixed_anova", "mixed_anova_unbalanced"])
def test_mixed_matches_pingouin(pg_dataset, name):
    df = pg_dataset(name)
    res = anova(df, dv="Scores", within="Time", between="Group", subject="Subject")
    assert res.design == "mixed"
    assert res.sources == ["Group", "Time", "Group * Time"]
    ref = pg.mixed_anova(df, dv="Scores", within="Time", between="Group", subject="Subject", correction=True)
    ref_ges = pg.mixed_anova(df, dv="Scores", within="Time", between="Group", subject="Subject", effsize="ng2")
    n, g = df.Subject.nunique(), df.Group.nunique()
    for i, (row, (_, r)) in enumerate(zip(res.rows, ref.iterrows())):
        assert (row["df"], row["df_error"]) == (r["DF1"], r["DF2"])
        close(
            [row["ss"], row["F"], row["p"], row["np2"], row["ges"]],
            [r["SS"], r["F"], r["p_unc"], r["np2"], ref_ges["ng2"].iloc[i]],
        )
        if i == 0:
            assert row["eps_gg"] is None and row["mauchly_w"] is None
            continue
        close(
            [row["eps_gg"], row["p_gg"], row["mauchly_w"], row["p_mauchly"]],
            [r["eps"], r["p_GG_corr"], r["W_spher"], r["p_spher"]],
        )
        # Huynh-Feldt-Lecoutre (car, afex, ez) with N subjects in g groups.
        d, gg = row["df"] // (g - 1 if i == 2 else 1), row["eps_gg"]
        hf = min(((n - g + 1) * d * gg - 2) / (d * (n - g - d * gg)), 1.0)
        close(row["eps_hf"], hf)


def test_mixed_with_two_within_factors_reduces_to_pingouin():
    # Group x (a: 3 levels) x (b: 2 levels). Main effects of a reduce to pingouin on the
    # means over b; the a x b effects to pingouin on the b difference scores.
    rng = np.random.default_rng(5)
    rows = []
    for s in range(15):
        group = ["ctl", "exp", "exp2"][s % 3]
        base = rng.normal()
        for a in range(3):
            for b in range(2):
                y = base + 0.4 * a * (s % 3) + 0.5 * b * a + rng.normal(0, 1 + a)
                rows.append(dict(subject=s, group=group, a=f"a{a}", b=f"b{b}", y=y))
    df = pd.DataFrame(rows)
    res = anova(df, dv="y", within=["a", "b"], between="group", subject="subject")
    assert res.sources == ["group", "a", "b", "group * a", "group * b", "a * b", "group * a * b"]
    mean_b = df.groupby(["subject", "group", "a"], as_index=False).y.mean()
    ref_a = pg.mixed_anova(mean_b, dv="y", within="a", between="group", subject="subject", correction=True)
    wide = df.pivot_table(index=["subject", "group", "a"], columns="b", values="y")
    diff = (wide["b0"] - wide["b1"]).rename("y").reset_index()
    ref_ab = pg.mixed_anova(diff, dv="y", within="a", between="group", subject="subject", correction=True)
    pairs = [
        ("group", ref_a, 0),
        ("a", ref_a, 1),
        ("group * a", ref_a, 2),
        ("a * b", ref_ab, 1),
        ("group * a * b", ref_ab, 2),
    ]
    for source, ref, i in pairs:
        row, r = res.row(source), ref.iloc[i]
        assert (row["df"], row["df_error"]) == (r["DF1"], r["DF2"])
        close([row["F"], row["p"], row["np2"]], [r["F"], r["p_unc"], r["np2"]])
        if i:
            close(
                [row["eps_gg"], row["p_gg"], row["mauchly_w"], row["p_mauchly"]],
                [r["eps"], r["p_GG_corr"], r["W_spher"], r["p_spher"]],
            )
    assert res.row("b")["eps_gg"] == 1.0 and res.row("b")["mauchly_w"] is None


def test_mixed_subject_in_two_groups_is_an_error(pg_dataset):
    df = pg_dataset("mixed_anova")
    df.loc[0, "Group"] = "Meditation" if df.loc[0, "Group"] == "Control" else "Control"
    with pytest.raises(ValueError, match="one level of the between factor 'Group'"):
        anova(df, dv="Scores", within="Time", between="Group", subject="Subject")
