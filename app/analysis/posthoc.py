"""Post hoc tests and effect-size intervals: paired t tests, Cohen's d_z, partial eta squared."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from itertools import combinations
from typing import Any

import numpy as np
from scipy import special

from ._data import as_columns, cell_means
from .nonparametric import _one_within, adjust_pvalues

__all__ = ["PairwiseTTestResult", "pairwise_ttests", "dz_confint", "partial_eta_squared_ci", "NP2_CI_LEVEL"]

#: Level of the partial eta squared intervals in ANOVA rows. Steiger (2004) recommends
#: 90 %: its lower limit is above 0 exactly when the F test at .05 rejects.
NP2_CI_LEVEL = 0.90
# Differences whose SD is at most this fraction of their scale count as constant.
_NO_SPREAD_RTOL = 1e-12


def _check_ci(ci: float) -> None:
    if not (isinstance(ci, (int, float)) and 0.0 < ci < 1.0):
        raise ValueError(f"ci must lie in (0, 1); got {ci!r}")


def dz_confint(t: float, n: int, ci: float = 0.95) -> tuple[float, float] | None:
    """Confidence interval of Cohen's d_z from a paired t statistic (noncentral t inverted).

    ``d_z = t / sqrt(n)``; the noncentrality ``delta`` of ``t`` (df = n − 1) is bounded by
    the values at which the observed ``t`` is the upper and lower ``(1 − ci)/2`` quantile
    (``scipy.special.nctdtrinc``), and ``d_z`` by ``delta / sqrt(n)`` (Steiger & Fouladi
    1997; MBESS ``ci.sm``).

    Parameters
    ----------
    t : float
        The paired t statistic.
    n : int
        Pairs (at least 2).
    ci : float, default 0.95

    Returns
    -------
    (low, high) or None
        None when ``t`` is not finite.

    Examples
    --------
    >>> low, high = dz_confint(2.5, 20)
    >>> round(low, 3), round(high, 3)
    (0.08, 1.025)
    """
    _check_ci(ci)
    if n < 2:
        raise ValueError(f"n must be at least 2; got {n!r}")
    if not np.isfinite(t):
        return None
    df = n - 1
    alpha = (1.0 - ci) / 2.0
    lo, hi = special.nctdtrinc(df, [1.0 - alpha, alpha], t)
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return None
    root = np.sqrt(n)
    return float(lo / root), float(hi / root)


def partial_eta_squared_ci(F: float, df1: float, df2: float, ci: float = NP2_CI_LEVEL) -> tuple[float, float] | None:
    """Confidence interval of partial eta squared from F (noncentral F inverted).

    The noncentrality ``lambda`` is bounded by the values at which the observed F is the
    upper and lower ``(1 − ci)/2`` quantile of the noncentral F (``scipy.special.
    ncfdtrinc``, the inversion of ``statsmodels.stats.oneway.confint_noncentrality``),
    each bound held at 0 where even ``lambda = 0`` puts F below that quantile; then
    ``eta2p = lambda / (lambda + df1 + df2 + 1)`` (Steiger 2004; MBESS ``ci.pvaf``,
    R ``effectsize::F_to_eta2``). Exact for fixed-effects between-subjects designs;
    the same conversion is the convention for repeated-measures effects.

    Parameters
    ----------
    F : float
    df1, df2 : float
        Effect and error degrees of freedom (positive).
    ci : float, default 0.90

    Returns
    -------
    (low, high) or None
        None when ``F`` is not a finite number >= 0.

    Examples
    --------
    >>> low, high = partial_eta_squared_ci(4.0, 2, 18)
    >>> round(low, 4), round(high, 4)
    (0.0121, 0.488)
    """
    _check_ci(ci)
    if not (df1 > 0 and df2 > 0):
        raise ValueError(f"df1 and df2 must be positive; got {df1!r}, {df2!r}")
    if F is None or not np.isfinite(F) or F < 0:
        return None
    alpha = (1.0 - ci) / 2.0
    central = float(special.fdtr(df1, df2, F))  # P(F' <= F | lambda = 0)
    bounds = []
    for p in (1.0 - alpha, alpha):
        if central <= p:  # F is not beyond this quantile even without an effect
            bounds.append(0.0)
            continue
        lam = float(special.ncfdtrinc(df1, df2, p, F))
        if not np.isfinite(lam):
            return None
        bounds.append(max(lam, 0.0))
    n = df1 + df2 + 1.0
    return bounds[0] / (bounds[0] + n), bounds[1] / (bounds[1] + n)


@dataclass(frozen=True)
class PairwiseTTestResult:
    """Paired t tests between every pair of levels of a within factor.

    Attributes
    ----------
    rows : list of dict
        One per pair: ``a``, ``b``, ``n``, ``mean_a``, ``mean_b``, ``mean_diff`` (a − b),
        ``sd_diff``, ``diff_ci`` (the mean difference's interval), ``t``, ``df``, ``p``
        (two-sided, uncorrected), ``p_holm``, ``p_bh``, ``p_adj`` (by ``p_adjust``),
        ``dz`` (mean difference / SD of the differences) and ``dz_ci``. Without spread in
        the differences, ``t``, ``p``, ``dz`` and their intervals are None (a note says
        so) and the pair does not count in the adjustments.
    p_adjust : str
    ci : float
    notes : list of str
    """

    rows: list[dict[str, Any]]
    p_adjust: str
    ci: float
    notes: list[str]


def pairwise_ttests(
    data: Any,
    dv: str,
    within: str | Sequence[str],
    subject: str,
    p_adjust: str | None = "holm",
    ci: float = 0.95,
) -> PairwiseTTestResult:
    """Paired t tests between every pair of levels of one within factor, Holm and BH adjusted.

    Parameters
    ----------
    data : mapping or sequence of mappings
        Long-format data (see :func:`app.analysis.anova`).
    dv : str
        The dependent variable's column.
    within : str
        The within factor (at least 2 levels).
    subject : str
        Subject column. Several rows of one subject × level are averaged and subjects
        missing a level are dropped listwise (both said in ``notes``).
    p_adjust : {"holm", "bh", "bonferroni", "none", None}, default "holm"
        Which adjustment fills ``p_adj``; ``p_holm`` and ``p_bh`` are always given.
    ci : float, default 0.95
        Level of ``diff_ci`` and ``dz_ci``.

    Returns
    -------
    PairwiseTTestResult

    Notes
    -----
    Each test is ``scipy.stats.ttest_rel(a, b)``; ``p_holm`` and ``p_bh`` are R's
    ``p.adjust`` "holm" and "BH" over the pairs (as ``pingouin.pairwise_tests`` with
    ``padjust="holm"`` / ``"fdr_bh"``). ``dz_ci`` inverts the noncentral t
    (:func:`dz_confint`).

    Examples
    --------
    >>> data = {"subject": [1, 1, 2, 2, 3, 3, 4, 4], "size": ["L", "S"] * 4,
    ...         "kg": [5.0, 4.0, 6.0, 5.5, 5.5, 4.0, 7.0, 6.0]}
    >>> row = pairwise_ttests(data, "kg", "size", "subject").rows[0]
    >>> row["a"], row["b"], round(row["t"], 3), round(row["dz"], 3)
    ('L', 'S', 4.899, 2.449)
    """
    name = _one_within(within, "pairwise_ttests")
    method = "none" if p_adjust is None else p_adjust
    if method not in ("holm", "bh", "bonferroni", "none"):
        raise ValueError(f"p_adjust must be 'holm', 'bh', 'bonferroni' or 'none'; got {p_adjust!r}")
    _check_ci(ci)
    notes: list[str] = []
    cols = as_columns(data, [dv, subject, name])
    cm = cell_means(cols, dv, subject, [name], notes)
    X = cm.Y
    n = X.shape[0]
    if n < 2:
        raise ValueError(f"pairwise_ttests needs at least 2 complete subjects; found {n}")
    levels = cm.levels[0]
    df = n - 1
    t_crit = float(special.stdtrit(df, 0.5 + ci / 2.0))
    rows = []
    for i, j in combinations(range(len(levels)), 2):
        d = X[:, i] - X[:, j]
        mean = float(d.mean())
        sd = float(d.std(ddof=1))
        scale = max(float(np.abs(X[:, [i, j]]).max()), 1e-300)
        row: dict[str, Any] = dict(
            a=levels[i],
            b=levels[j],
            n=n,
            mean_a=float(X[:, i].mean()),
            mean_b=float(X[:, j].mean()),
            mean_diff=mean,
            sd_diff=sd,
            diff_ci=None,
            t=None,
            df=df,
            p=None,
            p_holm=None,
            p_bh=None,
            p_adj=None,
            dz=None,
            dz_ci=None,
        )
        if sd <= _NO_SPREAD_RTOL * scale:
            notes.append(f"{levels[i]!r} − {levels[j]!r} is the same for every subject (no spread): no t, p or d_z.")
        else:
            se = sd / np.sqrt(n)
            t = mean / se
            row.update(
                t=float(t),
                p=float(2.0 * special.stdtr(df, -abs(t))),
                diff_ci=(float(mean - t_crit * se), float(mean + t_crit * se)),
                dz=mean / sd,
                dz_ci=dz_confint(t, n, ci),
            )
        rows.append(row)
    ps = [np.nan if r["p"] is None else r["p"] for r in rows]
    for key, adj in (("p_holm", "holm"), ("p_bh", "bh"), ("p_adj", method)):
        for r, value in zip(rows, adjust_pvalues(ps, adj)):
            r[key] = None if np.isnan(value) else float(value)
    return PairwiseTTestResult(rows=rows, p_adjust=method, ci=ci, notes=notes)
