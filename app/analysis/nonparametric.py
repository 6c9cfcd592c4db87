"""Rank tests for the ordinal ratings: Friedman with Kendall's W, pairwise Wilcoxon, Holm."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from itertools import combinations
from typing import Any

import numpy as np
from scipy import stats

from ._data import as_columns, as_name_list, cell_means

__all__ = [
    "FriedmanResult",
    "PairwiseResult",
    "friedman",
    "pairwise_wilcoxon",
    "adjust_pvalues",
    "signed_rank_test",
]


@dataclass(frozen=True)
class FriedmanResult:
    """Friedman test of one within factor.

    Attributes
    ----------
    source : str
        The within factor.
    chi2 : float
        Friedman's Q, corrected for ties (as ``scipy.stats.friedmanchisquare``).
    df : int
        Levels minus one.
    p : float
        Chi-square approximation.
    kendall_w : float
        Kendall's coefficient of concordance, ``chi2 / (n (k - 1))`` (tie-corrected,
        as ``pingouin.friedman``).
    n : int
        Complete subjects.
    k : int
        Levels.
    levels : list
    notes : list of str
    """

    source: str
    chi2: float
    df: int
    p: float
    kendall_w: float
    n: int
    k: int
    levels: list
    notes: list[str]


@dataclass(frozen=True)
class PairwiseResult:
    """Pairwise Wilcoxon signed-rank tests between the levels of one within factor.

    Attributes
    ----------
    rows : list of dict
        One per pair: ``a``, ``b``, ``n``, ``w`` (scipy's statistic: the smaller rank
        sum), ``p`` (uncorrected), ``p_adj``, ``rbc`` (matched-pairs rank-biserial
        correlation, positive when ``a`` > ``b``), ``median_diff`` (median of a - b).
    p_adjust : str
    notes : list of str
    """

    rows: list[dict[str, Any]]
    p_adjust: str
    notes: list[str]


def _one_within(within: str | Sequence[str], fn: str) -> str:
    names = as_name_list(within, "within")
    if len(names) != 1:
        raise ValueError(f"{fn} takes one within factor; got {names}")
    return names[0]


def friedman(data: Any, dv: str, within: str | Sequence[str], subject: str) -> FriedmanResult:
    """Friedman's rank test of one within factor, with Kendall's W.

    Parameters
    ----------
    data : mapping or sequence of mappings
        Long-format data (see :func:`app.analysis.anova`).
    dv : str
        Column of the ratings.
    within : str
        The within factor (at least 2 levels).
    subject : str
        Subject column. Several rows of one subject x level are averaged first and
        subjects missing a level are dropped listwise; both are reported in ``notes``.

    Returns
    -------
    FriedmanResult

    Raises
    ------
    ValueError
        For a missing column, a non-numeric dv, fewer than 2 levels or fewer than 2
        complete subjects.
    """
    name = _one_within(within, "friedman")
    notes: list[str] = []
    cols = as_columns(data, [dv, subject, name])
    cm = cell_means(cols, dv, subject, [name], notes)
    X = cm.Y
    n, k = X.shape
    if n < 2:
        raise ValueError(f"friedman needs at least 2 complete subjects; found {n}")
    ranks = stats.rankdata(X, axis=1)
    rank_sums = ranks.sum(axis=0)
    # Tie term sum(t^3 - t) per subject, from the sorted rows.
    ties = 0.0
    srt = np.sort(X, axis=1)
    for row in srt:
        _, t = np.unique(row, return_counts=True)
        ties += float((t**3 - t).sum())
    num = 12.0 * (rank_sums @ rank_sums) - 3.0 * n**2 * k * (k + 1) ** 2
    den = n * k * (k + 1) - ties / (k - 1)
    if den <= 0:  # every subject tied every level
        q, w, p = np.nan, np.nan, np.nan
        notes.append("All ratings are tied within every subject; the test is undefined.")
    else:
        q = num / den
        w = q / (n * (k - 1))
        p = float(stats.chi2.sf(q, k - 1))
    return FriedmanResult(
        source=name,
        chi2=float(q),
        df=k - 1,
        p=p,
        kendall_w=float(w),
        n=n,
        k=k,
        levels=cm.levels[0],
        notes=notes,
    )


def adjust_pvalues(p: Sequence[float], method: str | None = "holm") -> list[float]:
    """Adjust p values for multiple comparisons, as R ``p.adjust``.

    Parameters
    ----------
    p : sequence of float
        NaN (or None) marks a test that could not be run: it stays NaN and, as in R,
        does not count as a test.
    method : {"holm", "bh", "bonferroni", "none", None}
        Holm's step-down method, Benjamini-Hochberg's false discovery rate
        (``"BH"`` in R), Bonferroni, or no adjustment.

    Returns
    -------
    list of float

    Examples
    --------
    >>> adjust_pvalues([0.01, float("nan"), 0.04])
    [0.02, nan, 0.04]
    """
    p = np.array([np.nan if v is None else v for v in p], dtype=float)
    out = np.full(p.size, np.nan)
    ok = np.flatnonzero(~np.isnan(p))
    q = p[ok]
    m = q.size
    if method in (None, "none"):
        return p.tolist()
    if method == "bonferroni":
        out[ok] = np.minimum(q * m, 1.0)
    elif method == "holm":
        order = np.argsort(q, kind="stable")
        stepped = np.maximum.accumulate(q[order] * (m - np.arange(m)))
        adj = np.empty(m)
        adj[order] = np.minimum(stepped, 1.0)
        out[ok] = adj
    elif method == "bh":
        order = np.argsort(q, kind="stable")[::-1]
        stepped = np.minimum.accumulate(q[order] * m / (m - np.arange(m)))
        adj = np.empty(m)
        adj[order] = np.minimum(stepped, 1.0)
        out[ok] = adj
    else:
        raise ValueError(f"p_adjust must be 'holm', 'bh', 'bonferroni' or 'none'; got {method!r}")
    return out.tolist()


def signed_rank_test(d: Sequence[float]) -> tuple[float, float]:
    """Two-sided Wilcoxon signed-rank test of paired differences, as ``scipy.stats.wilcoxon``.

    Same statistic (the smaller rank sum, zeros dropped) and the same p value as
    ``scipy.stats.wilcoxon(d, correction=True)`` (``method="auto"``; the continuity
    correction of the normal approximation is R's and pingouin's default). Where scipy
    runs an exhaustive permutation test (ties or zeros with ``len(d) <= 13``), the exact
    null distribution of the positive rank sum is counted here by dynamic programming
    over the (doubled, integer) midranks instead: the same p in microseconds rather
    than seconds.

    Parameters
    ----------
    d : sequence of float
        Paired differences; at least one nonzero.

    Returns
    -------
    (w, p) : tuple of float
    """
    d = np.asarray(d, dtype=float)
    nz = d[d != 0]
    if nz.size == 0:
        raise ValueError("signed_rank_test needs at least one nonzero difference")
    ranks = stats.rankdata(np.abs(nz))
    ties = np.unique(ranks).size < ranks.size
    if not (ties or nz.size < d.size) or d.size > 13:
        res = stats.wilcoxon(d, correction=True)
        return float(res.statistic), float(res.pvalue)
    r_plus = float(ranks[nz > 0].sum())
    r_minus = float(ranks[nz < 0].sum())
    twice = np.rint(2 * ranks).astype(np.int64)  # midranks are multiples of 1/2
    counts = np.zeros(int(twice.sum()) + 1)
    counts[0] = 1.0
    for r in twice:  # each rank enters the positive sum or not, with equal chance
        counts[r:] = counts[r:] + counts[: counts.size - r].copy()
    total = counts.sum()
    t = int(round(2 * r_plus))
    p_le = counts[: t + 1].sum() / total
    p_ge = counts[t:].sum() / total
    return min(r_plus, r_minus), float(min(1.0, 2.0 * min(p_le, p_ge)))


def pairwise_wilcoxon(
    data: Any,
    dv: str,
    within: str | Sequence[str],
    subject: str,
    p_adjust: str | None = "holm",
) -> PairwiseResult:
    """Wilcoxon signed-rank tests between every pair of levels of a within factor.

    Parameters
    ----------
    data : mapping or sequence of mappings
        Long-format data.
    dv, within, subject : str
        As in :func:`friedman` (same averaging and listwise deletion).
    p_adjust : {"holm", "bonferroni", "none", None}, default "holm"
        Correction across the pairs.

    Returns
    -------
    PairwiseResult

    Notes
    -----
    Each test gives the numbers of ``scipy.stats.wilcoxon(a, b, correction=True)``
    (two-sided, zero differences dropped; exact p for up to 50 pairs without ties, the
    exact permutation p for up to 13 pairs with ties or zeros, else the normal
    approximation with continuity correction), as
    ``pingouin.pairwise_tests(parametric=False)``; see :func:`signed_rank_test`.
    """
    name = _one_within(within, "pairwise_wilcoxon")
    method = "none" if p_adjust is None else p_adjust
    if method not in ("holm", "bh", "bonferroni", "none"):
        raise ValueError(f"p_adjust must be 'holm', 'bh', 'bonferroni' or 'none'; got {p_adjust!r}")
    notes: list[str] = []
    cols = as_columns(data, [dv, subject, name])
    cm = cell_means(cols, dv, subject, [name], notes)
    X = cm.Y
    levels = cm.levels[0]
    rows = []
    for i, j in combinations(range(len(levels)), 2):
        a, b = X[:, i], X[:, j]
        d = a - b
        nz = d[d != 0]
        if nz.size == 0:
            w, p, rbc = np.nan, 1.0, 0.0
            notes.append(f"{levels[i]!r} and {levels[j]!r} are equal for every subject.")
        else:
            w, p = signed_rank_test(d)
            r = stats.rankdata(np.abs(nz))
            rbc = float((r[nz > 0].sum() - r[nz < 0].sum()) / r.sum())
        rows.append(
            dict(
                a=levels[i], b=levels[j], n=int(d.size), w=w, p=p, p_adj=None, rbc=rbc, median_diff=float(np.median(d))
            )
        )
    adjusted = adjust_pvalues([r["p"] for r in rows], method)
    for r, padj in zip(rows, adjusted):
        r["p_adj"] = padj
    return PairwiseResult(rows=rows, p_adjust=method, notes=notes)
