"""The confirmation test of an optimized assist: recommended against fixed setting, paired over subjects."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy import special, stats

from .nonparametric import signed_rank_test
from .posthoc import _NO_SPREAD_RTOL, _check_ci, dz_confint

__all__ = ["ARMS", "PairedComparison", "ConfirmationResult", "paired_comparison", "confirmation_test"]

#: The two arms of a confirmation block, in the order of the difference (first − second).
ARMS = ("recommended", "fixed")


@dataclass(frozen=True)
class PairedComparison:
    """A paired comparison of two arms over subjects: t test, Wilcoxon signed-rank test, d_z.

    Attributes
    ----------
    n : int
        Pairs (subjects with both arms).
    mean_a, mean_b : float or None
        Means of the two arms over the subjects.
    sd_a, sd_b : float or None
        Their sample SDs (n ≥ 2).
    mean_diff, sd_diff : float or None
        Mean and sample SD of the differences a − b (``sd_diff`` needs n ≥ 2).
    diff_ci : (float, float) or None
        The mean difference's ``ci`` interval (t distribution).
    t, df, p : float, int, float or None
        The paired t test (two-sided), as ``scipy.stats.ttest_rel(a, b)``.
    dz, dz_ci : float, (float, float) or None
        Cohen's d_z = mean / SD of the differences, and its noncentral-t interval.
    w, p_wilcoxon : float or None
        The Wilcoxon signed-rank test (two-sided), as ``scipy.stats.wilcoxon(a - b)``.
    rbc : float or None
        Matched-pairs rank-biserial correlation (positive when a > b).
    ci : float
    notes : list of str
        Why a statistic is missing: fewer than 2 pairs, no spread in the differences,
        every difference zero.
    """

    n: int
    mean_a: float | None
    mean_b: float | None
    sd_a: float | None
    sd_b: float | None
    mean_diff: float | None
    sd_diff: float | None
    diff_ci: tuple[float, float] | None
    t: float | None
    df: int | None
    p: float | None
    dz: float | None
    dz_ci: tuple[float, float] | None
    w: float | None
    p_wilcoxon: float | None
    rbc: float | None
    ci: float
    notes: list[str]

    def as_dict(self) -> dict[str, Any]:
        """The attributes as a plain dict (intervals as lists).

        Returns
        -------
        dict
        """
        out = asdict(self)
        for key in ("diff_ci", "dz_ci"):
            if out[key] is not None:
                out[key] = list(out[key])
        return out


def paired_comparison(a: Sequence[float], b: Sequence[float], *, ci: float = 0.95) -> PairedComparison:
    """Paired t test, Wilcoxon signed-rank test and Cohen's d_z of ``a − b``.

    Parameters
    ----------
    a, b : sequence of float
        One finite value per subject in each arm, in the same subject order.
    ci : float, default 0.95
        Level of ``diff_ci`` and ``dz_ci``.

    Returns
    -------
    PairedComparison
        Never infinite or NaN: a statistic that is undefined (fewer than 2 pairs, no
        spread in the differences, every difference zero) is None, and ``notes`` says why.

    Notes
    -----
    ``t`` and ``p`` are those of ``scipy.stats.ttest_rel(a, b)``; ``d_z`` and its interval
    as :func:`app.analysis.pairwise_ttests`; ``w`` and ``p_wilcoxon`` those of
    ``scipy.stats.wilcoxon(a - b, correction=True)`` (:func:`app.analysis.signed_rank_test`).

    Examples
    --------
    >>> r = paired_comparison([0.8, 0.7, 0.9, 0.6], [0.5, 0.6, 0.6, 0.55])
    >>> r.n, round(r.t, 3), round(r.dz, 3)
    (4, 2.852, 1.426)
    """
    _check_ci(ci)
    x = np.asarray(a, dtype=float)
    y = np.asarray(b, dtype=float)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(f"a and b must be 1-D and of equal length; got {x.shape} and {y.shape}")
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise ValueError("a and b must be finite")
    n = int(x.size)
    notes: list[str] = []
    empty = dict(diff_ci=None, t=None, df=None, p=None, dz=None, dz_ci=None, w=None, p_wilcoxon=None, rbc=None)
    if n == 0:
        notes.append("No subject has both arms: no test.")
        return PairedComparison(
            n=0,
            mean_a=None,
            mean_b=None,
            sd_a=None,
            sd_b=None,
            mean_diff=None,
            sd_diff=None,
            ci=ci,
            notes=notes,
            **empty,
        )
    d = x - y
    mean = float(d.mean())
    base = dict(n=n, mean_a=float(x.mean()), mean_b=float(y.mean()), mean_diff=mean, ci=ci, notes=notes)
    if n < 2:
        notes.append("One subject has both arms: no test (a paired test needs at least 2).")
        return PairedComparison(sd_a=None, sd_b=None, sd_diff=None, **base, **empty)
    sd = float(d.std(ddof=1))
    out: dict[str, Any] = {**empty, "df": n - 1}
    scale = max(float(np.abs(np.concatenate([x, y])).max()), 1e-300)
    if sd <= _NO_SPREAD_RTOL * scale:
        notes.append("The difference is the same for every subject (no spread): no t, p or d_z.")
    else:
        se = sd / np.sqrt(n)
        t = mean / se
        t_crit = float(special.stdtrit(n - 1, 0.5 + ci / 2.0))
        out.update(
            t=float(t),
            p=float(2.0 * special.stdtr(n - 1, -abs(t))),
            diff_ci=(float(mean - t_crit * se), float(mean + t_crit * se)),
            dz=mean / sd,
            dz_ci=dz_confint(t, n, ci),
        )
    nonzero = d[d != 0]
    if nonzero.size == 0:
        notes.append("Every difference is zero: no signed-rank test.")
    else:
        w, p_w = signed_rank_test(d)
        ranks = stats.rankdata(np.abs(nonzero))
        out.update(
            w=float(w),
            p_wilcoxon=float(p_w),
            rbc=float((ranks[nonzero > 0].sum() - ranks[nonzero < 0].sum()) / ranks.sum()),
        )
    return PairedComparison(sd_a=float(x.std(ddof=1)), sd_b=float(y.std(ddof=1)), sd_diff=sd, **base, **out)


@dataclass(frozen=True)
class ConfirmationResult:
    """The confirmation test of one measure.

    Attributes
    ----------
    measure : str
        The measure's column (e.g. ``"objective"``, ``"maneuverability"``).
    subjects : list of dict
        One per subject in first-seen order: ``subject``, ``recommended``, ``fixed`` (the
        subject's mean in each arm, None without trials), ``n_recommended``, ``n_fixed``.
    test : PairedComparison
        recommended − fixed over the subjects with both arms.
    notes : list of str
        Subjects left out for a missing arm, rows without a value.
    """

    measure: str
    subjects: list[dict[str, Any]]
    test: PairedComparison
    notes: list[str]

    def as_dict(self) -> dict[str, Any]:
        """``measure``, ``subjects``, ``test`` (:meth:`PairedComparison.as_dict`) and ``notes``.

        Returns
        -------
        dict
        """
        return {"measure": self.measure, "subjects": self.subjects, "test": self.test.as_dict(), "notes": self.notes}


def confirmation_test(
    rows: Sequence[Mapping[str, Any]],
    measure: str,
    *,
    subject: str = "subject",
    arm: str = "arm",
    ci: float = 0.95,
) -> ConfirmationResult:
    """Recommended against fixed setting over subjects: each subject's mean per arm, then a paired test.

    Parameters
    ----------
    rows : sequence of mappings
        One per confirmation trial, with ``subject``, ``arm`` (``"recommended"`` or
        ``"fixed"``) and the measure's value (None: not answered, left out).
    measure : str
        The column of the value.
    subject, arm : str
        Column names.
    ci : float, default 0.95

    Returns
    -------
    ConfirmationResult

    Examples
    --------
    >>> rows = [{"subject": s, "arm": a, "objective": v} for s, a, v in [
    ...     ("S1", "recommended", 0.8), ("S1", "fixed", 0.5), ("S2", "recommended", 0.7),
    ...     ("S2", "fixed", 0.6), ("S3", "recommended", 0.9), ("S3", "fixed", 0.6)]]
    >>> r = confirmation_test(rows, "objective")
    >>> r.test.n, round(r.test.mean_diff, 3)
    (3, 0.233)
    """
    _check_ci(ci)
    sums: dict[Any, dict[str, list[float]]] = {}
    missing = 0
    for i, row in enumerate(rows):
        level = row[arm]
        if level not in ARMS:
            raise ValueError(f"row {i}: {arm} must be 'recommended' or 'fixed'; got {level!r}")
        per_arm = sums.setdefault(row[subject], {a: [] for a in ARMS})
        value = row.get(measure)
        if value is None or (isinstance(value, float) and np.isnan(value)):
            missing += 1
            continue
        value = float(value)
        if not np.isfinite(value):
            raise ValueError(f"row {i}: {measure} must be finite; got {value}")
        per_arm[level].append(value)
    notes: list[str] = []
    if missing:
        notes.append(f"{missing} trial(s) without a {measure} value left out.")
    subjects = []
    a, b, dropped = [], [], []
    for code, per_arm in sums.items():
        rec, fix = per_arm["recommended"], per_arm["fixed"]
        subjects.append(
            {
                "subject": code,
                "recommended": float(np.mean(rec)) if rec else None,
                "fixed": float(np.mean(fix)) if fix else None,
                "n_recommended": len(rec),
                "n_fixed": len(fix),
            }
        )
        if rec and fix:
            a.append(subjects[-1]["recommended"])
            b.append(subjects[-1]["fixed"])
        else:
            dropped.append(str(code))
    if dropped:
        notes.append(f"Left out for a missing arm: {', '.join(dropped)}.")
    return ConfirmationResult(measure=measure, subjects=subjects, test=paired_comparison(a, b, ci=ci), notes=notes)
