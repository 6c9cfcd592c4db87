"""Analysis of variance: between-subjects, repeated-measures and mixed designs.

Between-subjects designs (1-3 factors) are fitted as linear models with sum-to-zero
coding, so type 1, 2 and 3 sums of squares match ``statsmodels.anova_lm`` (type 3
with ``C(x, Sum)``). Repeated-measures designs (1-3 within factors, optionally with one
between factor) are computed from the subject x cell table of means through
orthonormal contrasts of each effect, the construction R (``car``, ``afex``, ``ez``),
SPSS and JASP use; the same contrasts give Mauchly's W, the Greenhouse-Geisser epsilon
and the Huynh-Feldt-Lecoutre epsilon (see ``docs/analysis.md``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import combinations
from math import prod
from typing import Any

import numpy as np
from scipy import special

from ._data import as_columns, as_name_list, cell_means, factorize, numeric_column
from .posthoc import NP2_CI_LEVEL, partial_eta_squared_ci

__all__ = ["AnovaResult", "anova", "ROW_KEYS", "ERROR_VARIANCE_RTOL"]

#: Error sums of squares at or below this fraction of the total sum of squares count as
#: "no error variance": F, p and the effect sizes are then None (never inf or 1e32).
ERROR_VARIANCE_RTOL = 1e-10
NO_ERROR_VARIANCE = (
    "no error variance: the error sum of squares is at most 1e-10 of the total, so F, p and the "
    "effect sizes are not defined"
)

#: Keys of every row of :attr:`AnovaResult.rows`, in display order.
ROW_KEYS = (
    "source",
    "ss",
    "df",
    "ms",
    "F",
    "p",
    "np2",
    "df_error",
    "ss_error",
    "ges",
    "eps_gg",
    "p_gg",
    "eps_hf",
    "p_hf",
    "mauchly_w",
    "p_mauchly",
    "np2_ci_low",
    "np2_ci_high",
)


@dataclass(frozen=True)
class AnovaResult:
    """An ANOVA table.

    Attributes
    ----------
    rows : list of dict
        One dict per source with the keys of :data:`ROW_KEYS`; a key that does not
        apply to a row (e.g. ``eps_gg`` of a between-subjects effect) holds ``None``.
        ``np2_ci_low`` and ``np2_ci_high`` bound ``np2`` at
        :data:`app.analysis.posthoc.NP2_CI_LEVEL` (90 %), from the uncorrected F and
        df (:func:`app.analysis.partial_eta_squared_ci`).
    notes : list of str
        What was done to the data on the way (trials averaged, subjects dropped, ...).
    design : {"between", "within", "mixed"}
    dv : str
    between, within : tuple of str
    subject : str or None
    ss_type : int or None
        Type of sums of squares for between-subjects designs; ``None`` otherwise.
    n_subjects : int or None
        Subjects analysed (repeated-measures and mixed designs).
    n_obs : int
        Values analysed (after averaging trials, in repeated-measures designs).
    levels : dict
        Factor name -> levels analysed, in table order.
    """

    rows: list[dict[str, Any]]
    notes: list[str]
    design: str
    dv: str
    between: tuple[str, ...] = ()
    within: tuple[str, ...] = ()
    subject: str | None = None
    ss_type: int | None = None
    n_subjects: int | None = None
    n_obs: int = 0
    levels: dict[str, list] = field(default_factory=dict)

    def row(self, source: str) -> dict[str, Any]:
        """The row of ``source`` (a factor name, ``"a * b"``, ``"Residual"`` or the subject).

        Raises
        ------
        KeyError
            If no row has that source.
        """
        for r in self.rows:
            if r["source"] == source:
                return r
        raise KeyError(f"no row {source!r}; sources: {[r['source'] for r in self.rows]}")

    @property
    def sources(self) -> list[str]:
        """Sources in table order."""
        return [r["source"] for r in self.rows]


def anova(
    data: Any,
    dv: str,
    between: str | list[str] | None = None,
    within: str | list[str] | None = None,
    subject: str | None = None,
    ss_type: int = 2,
) -> AnovaResult:
    """Analysis of variance for between-subjects, repeated-measures and mixed designs.

    Parameters
    ----------
    data : mapping or sequence of mappings
        Long-format data: a mapping of column name to sequence, a sequence of dicts
        (one per row), or a data frame.
    dv : str
        Column of the dependent variable (numeric; missing values drop their row).
    between : str or list of str, optional
        Between-subjects factors: 1-3 without ``within``, at most 1 with it.
    within : str or list of str, optional
        Within-subject factors (1-3). Needs ``subject``. Several rows for one
        subject x cell are averaged; subjects missing a cell are dropped listwise.
        With one within factor and no between factor (a randomized block design,
        one value per cell), the subject row carries its F against the residual.
    subject : str, optional
        Column identifying subjects. Required with ``within``; with ``between`` alone,
        rows of one subject are averaged first.
    ss_type : {1, 2, 3}, default 2
        Sums of squares of between-subjects designs (type 3 uses sum-to-zero
        contrasts). Repeated-measures designs with complete cells are orthogonal, so
        the type does not matter there; mixed designs accept only type 2.

    Returns
    -------
    AnovaResult
        ``rows`` in the order main effects, two-way, three-way interactions (between
        factor first in mixed designs), then the subject row (repeated-measures only)
        or ``Residual`` (between-subjects only); ``notes`` on the data handling.

    Raises
    ------
    ValueError
        For a missing column, a non-numeric ``dv``, a factor with fewer than 2 levels,
        an empty between-subjects cell, no replication, too few subjects, a subject in
        two between groups, or an unsupported design.

    Notes
    -----
    Greenhouse-Geisser: ``tr(M)^2 / (d tr(M^2))`` with ``M`` the covariance of the
    effect's orthonormal contrasts (pooled within groups in mixed designs).
    Huynh-Feldt: the Huynh-Feldt-Lecoutre form of R ``car``/``afex``/``ez``,
    ``((N - g + 1) d GG - 2) / (d (N - g - d GG))`` capped at 1, which for ``g = 1``
    is the original Huynh-Feldt formula (``pingouin.epsilon(correction="hf")``); when
    its denominator is not positive (N - g <= d GG, e.g. 2 subjects) it is undefined
    and epsilon HF is epsilon GG. Error sums of squares at most
    :data:`ERROR_VARIANCE_RTOL` times the total sum of squares mean no error
    variance: F, p and the effect sizes of the rows tested against that error are
    None and ``notes`` says "no error variance".
    Mauchly's p uses R's second-order chi-square approximation. A 1-df effect has
    epsilon 1 and no Mauchly test. Generalized eta squared treats every factor as
    manipulated (Olejnik & Algina 2003; ``ez``/``afex`` default).

    Examples
    --------
    >>> data = {"subject": [1, 1, 2, 2, 3, 3], "size": ["L", "S"] * 3,
    ...         "score": [3.0, 2.0, 4.0, 2.5, 3.5, 3.0]}
    >>> res = anova(data, dv="score", within="size", subject="subject")
    >>> res.sources
    ['size', 'subject']
    """
    between = as_name_list(between, "between")
    within = as_name_list(within, "within")
    if not isinstance(dv, str):
        raise ValueError(f"dv must be a column name; got {dv!r}")
    if not between and not within:
        raise ValueError("anova needs at least one factor in between= or within=")
    factors = between + within
    if len(set(factors)) != len(factors):
        raise ValueError(f"a column is both a between and a within factor: {factors}")
    if dv in factors:
        raise ValueError(f"dv {dv!r} is also listed as a factor")
    if subject is not None and (subject in factors or subject == dv):
        raise ValueError(f"subject column {subject!r} is also the dv or a factor")
    if ss_type not in (1, 2, 3):
        raise ValueError(f"ss_type must be 1, 2 or 3; got {ss_type!r}")
    if within:
        if subject is None:
            raise ValueError("a design with within= factors needs subject= (the subject column)")
        if len(within) > 3:
            raise ValueError(f"at most 3 within factors are supported; got {within}")
        if len(between) > 1:
            raise ValueError(f"a mixed design takes one between factor; got {between}")
        if between and ss_type != 2:
            raise ValueError("mixed designs use type 2 sums of squares; pass ss_type=2")
        return _within_anova(data, dv, within, between[0] if between else None, subject)
    if len(between) > 3:
        raise ValueError(f"at most 3 between factors are supported; got {between}")
    return _between_anova(data, dv, between, subject, ss_type)


# --------------------------------------------------------------------------- helpers


def _row(source: str, ss: float, df: int, **values: Any) -> dict[str, Any]:
    row = dict.fromkeys(ROW_KEYS)
    row.update(source=source, ss=float(ss), df=int(df), ms=float(ss) / df)
    for key, value in values.items():
        row[key] = None if value is None else float(value)
    if row["df_error"] is not None:
        row["df_error"] = int(row["df_error"])
    if row["F"] is not None and row["np2"] is not None and row["df_error"]:
        interval = partial_eta_squared_ci(row["F"], row["df"], row["df_error"], NP2_CI_LEVEL)
        if interval is not None:
            row["np2_ci_low"], row["np2_ci_high"] = interval
    return row


def _f_test(ss: float, df: int, ss_err: float, df_err: int, floor: float = 0.0) -> tuple[float | None, float | None]:
    """F and p, or (None, None) when the error SS is at most ``floor`` (no error variance)."""
    if ss_err > floor and ss_err > 0:
        F = (ss / df) / (ss_err / df_err)
        return F, float(special.fdtrc(df, df_err, F))
    return None, None


def _ratio(num: float, den: float) -> float | None:
    return num / den if den > 0 else None


def _drop_missing_dv(y: np.ndarray, dv: str, notes: list[str]) -> np.ndarray:
    """Mask of rows to keep; infinities are errors, NaN/None rows are dropped with a note."""
    if np.isinf(y).any():
        row = int(np.flatnonzero(np.isinf(y))[0])
        raise ValueError(f"column {dv!r} (dv) must be finite; row {row} is {y[row]}")
    keep = ~np.isnan(y)
    n_missing = int(y.size - keep.sum())
    if n_missing:
        notes.append(f"Dropped {n_missing} row(s) with a missing {dv!r}.")
    return keep


def _check_levels(name: str, levels: list, role: str) -> None:
    if len(levels) < 2:
        raise ValueError(f"{role} factor {name!r} needs at least 2 levels; found {len(levels)}: {levels}")


def _orthonormal_contrasts(k: int) -> np.ndarray:
    """(k, k - 1) normalised Helmert contrasts: orthonormal and orthogonal to the mean."""
    C = np.zeros((k, k - 1))
    for j in range(1, k):
        C[:j, j - 1] = 1.0
        C[j, j - 1] = -float(j)
        C[:, j - 1] /= np.sqrt(j * (j + 1.0))
    return C


def _sum_coding(codes: np.ndarray, k: int) -> np.ndarray:
    """(n, k - 1) sum-to-zero (deviation) coding: the last level is -1 in every column."""
    X = np.zeros((codes.size, k - 1))
    rows = np.flatnonzero(codes < k - 1)
    X[rows, codes[rows]] = 1.0
    X[codes == k - 1] = -1.0
    return X


def _terms(n_factors: int) -> list[tuple[int, ...]]:
    return [c for r in range(1, n_factors + 1) for c in combinations(range(n_factors), r)]


def _mean_note(counts: np.ndarray, n_rows: int, unit: str, notes: list[str]) -> None:
    used = counts[counts > 0]
    if used.size and used.max() > 1:
        lo, hi = int(used.min()), int(used.max())
        spread = f"{lo} per {unit}" if lo == hi else f"{lo}-{hi} per {unit}"
        notes.append(f"Averaged several trials per {unit}: {n_rows} rows into {used.size} means ({spread}).")


# --------------------------------------------------------------------------- between


def _between_anova(data: Any, dv: str, between: list[str], subject: str | None, ss_type: int) -> AnovaResult:
    notes: list[str] = []
    cols = as_columns(data, [dv, *between, *([subject] if subject else [])])
    y = numeric_column(cols[dv], dv)
    keep = _drop_missing_dv(y, dv, notes)
    y = y[keep]
    coded = [factorize(cols[name][keep], name) for name in between]
    for name, (levels, _) in zip(between, coded):
        _check_levels(name, levels, "between")
    shape = tuple(len(levels) for levels, _ in coded)
    codes = [c for _, c in coded]

    if subject is not None:
        y, codes = _subject_means(y, codes, shape, cols[subject][keep], subject, between, notes)

    n_cells = prod(shape)
    cell = np.ravel_multi_index(codes, shape)
    counts = np.bincount(cell, minlength=n_cells)
    empty = np.flatnonzero(counts == 0)
    if empty.size:
        missing = [
            ", ".join(
                f"{name}={coded[j][0][i]!r}" for j, (name, i) in enumerate(zip(between, np.unravel_index(e, shape)))
            )
            for e in empty[:3]
        ]
        raise ValueError(
            f"every combination of {between} needs at least one value; "
            f"{empty.size} empty, e.g. ({'); ('.join(missing)})"
        )
    n = y.size
    df_resid = n - n_cells
    if df_resid < 1:
        raise ValueError(
            f"a between-subjects design needs replication: {n} values in {n_cells} cells "
            "leave no residual degrees of freedom"
        )

    terms = _terms(len(between))
    blocks = [_sum_coding(c, k) for c, k in zip(codes, shape)]
    term_cols: dict[tuple[int, ...], np.ndarray] = {}
    for term in terms:
        X = np.ones((n, 1))
        for j in term:
            X = (X[:, :, None] * blocks[j][:, None, :]).reshape(n, -1)
        term_cols[term] = X
    yc = y - y.mean()  # the intercept is in every model; centring helps the conditioning

    cache: dict[frozenset, float] = {}

    def rss(model: frozenset) -> float:
        if model not in cache:
            if model:
                X = np.column_stack([np.ones(n)] + [term_cols[t] for t in terms if t in model])
                q, _ = np.linalg.qr(X)
                resid = yc - q @ (q.T @ yc)
            else:
                resid = yc
            cache[model] = float(resid @ resid)
        return cache[model]

    full = frozenset(terms)
    rss_full = rss(full)
    floor = ERROR_VARIANCE_RTOL * float(yc @ yc)
    if rss_full <= floor:
        notes.append(NO_ERROR_VARIANCE)
    rows = []
    for i, term in enumerate(terms):
        if ss_type == 1:
            reduced = frozenset(terms[:i])
            ss = rss(reduced) - rss(reduced | {term})
        elif ss_type == 2:
            reduced = frozenset(t for t in terms if not set(term) <= set(t))
            ss = rss(reduced) - rss(reduced | {term})
        else:
            ss = rss(full - {term}) - rss_full
        ss = max(ss, 0.0)
        df = prod(shape[j] - 1 for j in term)
        F, p = _f_test(ss, df, rss_full, df_resid, floor)
        np2 = _ratio(ss, ss + rss_full) if F is not None else None
        rows.append(
            _row(
                " * ".join(between[j] for j in term),
                ss,
                df,
                F=F,
                p=p,
                np2=np2,
                df_error=df_resid,
                ss_error=rss_full,
                ges=np2,
            )
        )
    rows.append(_row("Residual", rss_full, df_resid))
    return AnovaResult(
        rows=rows,
        notes=notes,
        design="between",
        dv=dv,
        between=tuple(between),
        subject=subject,
        ss_type=ss_type,
        n_obs=n,
        levels={name: levels for name, (levels, _) in zip(between, coded)},
    )


def _subject_means(y, codes, shape, subj_col, subject, between, notes):
    """Average the rows of each subject (between-subjects design with a subject column)."""
    s_levels, s_codes = factorize(subj_col, subject)
    n_s = len(s_levels)
    cell = np.ravel_multi_index(codes, shape)
    n_cells = prod(shape)
    seen = np.bincount(s_codes * n_cells + cell, minlength=n_s * n_cells).reshape(n_s, n_cells)
    multi = np.flatnonzero((seen > 0).sum(axis=1) > 1)
    if multi.size:
        names = ", ".join(repr(s_levels[i]) for i in multi[:5])
        raise ValueError(
            f"each subject must sit in one cell of the between factors {between}; "
            f"{multi.size} subject(s) appear in several: {names}"
        )
    counts = seen.sum(axis=1)
    _mean_note(counts, y.size, "subject", notes)
    means = np.bincount(s_codes, weights=y, minlength=n_s) / counts
    subj_cell = seen.argmax(axis=1)
    return means, list(np.unravel_index(subj_cell, shape))


# --------------------------------------------------------------------------- within


def _within_anova(data: Any, dv: str, within: list[str], between: str | None, subject: str) -> AnovaResult:
    notes: list[str] = []
    names = [dv, subject, *within, *([between] if between else [])]
    cols = as_columns(data, names)
    cm = cell_means(cols, dv, subject, within, notes)
    shape, n_cells, Y, N = cm.shape, prod(cm.shape), cm.Y, cm.Y.shape[0]
    n_s = len(cm.all_subjects)

    groups = None
    if between is not None:
        b_levels, b_codes = factorize(cols[between][cm.keep_rows], between)
        n_b = len(b_levels)
        s_codes = cm.subject_codes
        seen = np.bincount(s_codes * n_b + b_codes, minlength=n_s * n_b).reshape(n_s, n_b) > 0
        multi = np.flatnonzero(seen.sum(axis=1) > 1)
        if multi.size:
            bad = ", ".join(repr(cm.all_subjects[i]) for i in multi[:5])
            raise ValueError(
                f"each subject must belong to one level of the between factor {between!r}; "
                f"{multi.size} subject(s) appear in several: {bad}"
            )
        groups = seen.argmax(axis=1)

    if groups is not None:
        present, g = np.unique(groups[cm.complete], return_inverse=True)
        G = present.size
        b_used = [b_levels[i] for i in present]
        if G < 2:
            raise ValueError(
                f"between factor {between!r} needs at least 2 levels with complete subjects; found {G}: {b_used}"
            )
        if n_b > G:
            lost = [b_levels[i] for i in range(n_b) if i not in set(present.tolist())]
            notes.append(f"Level(s) {lost} of {between!r} have no complete subject left.")
        n_g = np.bincount(g, minlength=G).astype(float)
    else:
        G, g, n_g = 1, np.zeros(N, dtype=np.intp), np.array([float(N)])
    df_s = N - G
    if df_s < 1:
        raise ValueError(f"needs more complete subjects than between groups ({G}); found {N}")

    onehot = np.zeros((N, G))
    onehot[np.arange(N), g] = 1.0

    def split(Z: np.ndarray) -> tuple[float, float, float, np.ndarray]:
        """SS of the grand mean, of the group means around it, and the within-group residual."""
        zbar = Z.mean(axis=0)
        Zg = (onehot.T @ Z) / n_g[:, None]
        R = Z - Zg[g]
        dev = Zg - zbar
        return (
            float(N * zbar @ zbar),
            float(n_g @ (dev * dev).sum(axis=1)),
            float((R * R).sum()),
            R,
        )

    # Subject level: the mean of each subject's cells, scaled to the long-format SS.
    z0 = Y.sum(axis=1, keepdims=True) / np.sqrt(n_cells)
    z0 = z0 - z0.mean()
    _, ss_between, ss_subj_err, _ = split(z0)
    ss_subjects = float(z0[:, 0] @ z0[:, 0])

    factor_c = [_orthonormal_contrasts(k) for k in shape]
    factor_u = [np.full((k, 1), 1.0 / np.sqrt(k)) for k in shape]
    effects = []
    for term in _terms(len(within)):
        C = np.ones((1, 1))
        for j in range(len(within)):
            C = np.kron(C, factor_c[j] if j in term else factor_u[j])
        ss, ss_inter, ss_err, R = split(Y @ C)
        d = C.shape[1]
        sph = _sphericity(R, df_s, n_cells)
        effects.append((term, d, ss, ss_inter, ss_err, sph))

    ss_error_total = ss_subj_err + sum(e[4] for e in effects)
    centred = Y - Y.mean()
    floor = ERROR_VARIANCE_RTOL * float((centred * centred).sum())
    null_rows: list[str] = []

    def within_row(source, ss, df, ss_err, df_err, sph):
        F, p = _f_test(ss, df, ss_err, df_err, floor)
        gg, hf, w, p_w = sph
        if F is None:
            null_rows.append(source)
            p_gg = p_hf = None
        else:
            p_gg = float(special.fdtrc(df * gg, df_err * gg, F))
            p_hf = float(special.fdtrc(df * hf, df_err * hf, F)) if hf is not None else None
        return _row(
            source,
            ss,
            df,
            F=F,
            p=p,
            np2=_ratio(ss, ss + ss_err) if F is not None else None,
            df_error=df_err,
            ss_error=ss_err,
            ges=_ratio(ss, ss + ss_error_total) if F is not None else None,
            eps_gg=gg,
            p_gg=p_gg,
            eps_hf=hf,
            p_hf=p_hf,
            mauchly_w=w,
            p_mauchly=p_w,
        )

    rows = []
    if between is None:
        for term, d, ss, _, ss_err, sph in effects:
            source = " * ".join(within[j] for j in term)
            rows.append(within_row(source, ss, d, ss_err, d * df_s, sph))
        if len(within) == 1:
            # Randomized block: subjects tested against the same residual as the treatment.
            _, d, _, _, ss_err, _ = effects[0]
            F, p = _f_test(ss_subjects, N - 1, ss_err, d * df_s, floor)
            if F is None:
                null_rows.append(subject)
            rows.append(
                _row(
                    subject,
                    ss_subjects,
                    N - 1,
                    F=F,
                    p=p,
                    np2=_ratio(ss_subjects, ss_subjects + ss_err) if F is not None else None,
                    df_error=d * df_s,
                    ss_error=ss_err,
                )
            )
        else:
            rows.append(_row(subject, ss_subjects, N - 1))
    else:
        by_term = {e[0]: e for e in effects}
        names_all = [between, *within]
        for full_term in _terms(len(names_all)):
            source = " * ".join(names_all[j] for j in full_term)
            if full_term == (0,):
                F, p = _f_test(ss_between, G - 1, ss_subj_err, df_s, floor)
                if F is None:
                    null_rows.append(source)
                rows.append(
                    _row(
                        source,
                        ss_between,
                        G - 1,
                        F=F,
                        p=p,
                        np2=_ratio(ss_between, ss_between + ss_subj_err) if F is not None else None,
                        df_error=df_s,
                        ss_error=ss_subj_err,
                        ges=_ratio(ss_between, ss_between + ss_error_total) if F is not None else None,
                    )
                )
                continue
            w_term = tuple(j - 1 for j in full_term if j > 0)
            _, d, ss, ss_inter, ss_err, sph = by_term[w_term]
            if full_term[0] == 0:
                rows.append(within_row(source, ss_inter, (G - 1) * d, ss_err, d * df_s, sph))
            else:
                rows.append(within_row(source, ss, d, ss_err, d * df_s, sph))
    if null_rows:
        notes.append(f"{NO_ERROR_VARIANCE} ({', '.join(null_rows)}).")
    if any(d > df_s for _, d, *_ in effects):
        notes.append(
            f"Mauchly's test needs at least as many error degrees of freedom ({df_s}) as "
            "contrasts of the effect; not reported where it has fewer."
        )
    levels = dict(zip(within, cm.levels))
    if between is not None:
        levels[between] = b_used
    return AnovaResult(
        rows=rows,
        notes=notes,
        design="mixed" if between else "within",
        dv=dv,
        between=(between,) if between else (),
        within=tuple(within),
        subject=subject,
        ss_type=None,
        n_subjects=N,
        n_obs=int(Y.size),
        levels=levels,
    )


def _sphericity(R: np.ndarray, df_resid: int, n_cells: int):
    """GG and HF epsilon, Mauchly's W and its p from the contrast residuals ``R`` (N, d).

    ``df_resid`` is N - g (g between groups). Mauchly's p follows R ``mauchly.test``:
    the second-order term uses the total number of within cells ``n_cells``.
    """
    d = R.shape[1]
    if d == 1:
        return 1.0, 1.0, None, None
    M = (R.T @ R) / df_resid
    tr = np.trace(M)
    tr2 = float((M * M).sum())
    gg = min(tr * tr / (d * tr2), 1.0) if tr2 > 0 else 1.0
    den = d * (df_resid - d * gg)
    # With too few subjects (N - g <= d GG) the Huynh-Feldt estimator's denominator is
    # not positive and the estimator undefined: fall back to GG, the conservative
    # estimate, rather than to 1 (no correction).
    raw = ((df_resid + 1) * d * gg - 2) / den if den > 1e-9 * d else None
    hf = min(raw, 1.0) if raw is not None and raw >= 1.0 / d else gg
    if df_resid < d:
        return gg, hf, None, None
    sign, logdet = np.linalg.slogdet(M)
    if sign <= 0 or tr <= 0:
        return gg, hf, 0.0, 0.0
    log_w = logdet - d * np.log(tr / d)
    w = float(np.exp(log_w))
    dof = d * (d + 1) / 2 - 1
    f = 1 - (2 * d**2 + d + 2) / (6 * d * df_resid)
    w2 = (d + 2) * (d - 1) * (d - 2) * (2 * d**3 + 6 * d**2 + 3 * n_cells + 2) / (288 * (df_resid * d * f) ** 2)
    chi_sq = -df_resid * f * log_w
    p1 = special.chdtrc(dof, chi_sq)
    p2 = special.chdtrc(dof + 4, chi_sq)
    return gg, hf, w, float(p1 + w2 * (p2 - p1))
