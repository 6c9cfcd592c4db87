"""APA-style text for statistics in the report: p values, F, t, chi-square, mean (SD)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

__all__ = ["format_p", "format_f", "format_t", "format_chi2", "format_m_sd", "format_paired", "no_leading_zero"]


def _missing(x: Any) -> bool:
    return x is None or (isinstance(x, float) and math.isnan(x))


def no_leading_zero(x: float, digits: int) -> str:
    """``x`` to ``digits`` decimals without the leading zero (for values bounded by 1).

    Parameters
    ----------
    x : float
    digits : int

    Returns
    -------
    str

    Examples
    --------
    >>> no_leading_zero(0.0412, 2)
    '.04'
    >>> no_leading_zero(-0.5, 3)
    '-.500'
    """
    text = f"{x:.{digits}f}"
    if text.startswith("0."):
        return text[1:]
    if text.startswith("-0."):
        return "-" + text[2:]
    return text


def format_p(p: float | None, digits: int = 3) -> str:
    """APA p value: ``"p = .662"``, ``"p < .001"``, ``"p > .999"``.

    Parameters
    ----------
    p : float or None
    digits : int, default 3

    Returns
    -------
    str
        ``"p = n/a"`` for None or NaN.
    """
    if _missing(p):
        return "p = n/a"
    floor = 10.0**-digits
    if p < floor:
        return f"p < {no_leading_zero(floor, digits)}"
    if p >= 1.0 - floor / 2:
        return f"p > {no_leading_zero(1.0 - floor, digits)}"
    return f"p = {no_leading_zero(p, digits)}"


def _df(value: float, corrected: bool) -> str:
    if corrected:
        return f"{value:.2f}"
    return f"{value:.0f}" if float(value).is_integer() else f"{value:.2f}"


def format_f(row: Mapping[str, Any], correction: str | None = "gg", digits: int = 2) -> str:
    """APA F test of one ANOVA row: ``"F(2, 18) = 0.42, p = .662, η²p = .04"``.

    Parameters
    ----------
    row : mapping
        A row of :attr:`AnovaResult.rows` (``F``, ``df``, ``df_error``, ``p``, ``np2``,
        and ``eps_gg``/``p_gg`` or ``eps_hf``/``p_hf`` for the correction).
    correction : {"gg", "hf", None}, default "gg"
        When the row's epsilon is below 1, show the corrected df (df x epsilon, two
        decimals) and the corrected p.
    digits : int, default 2
        Decimals of F and partial eta squared.

    Returns
    -------
    str

    Raises
    ------
    ValueError
        If the row has no F test (e.g. ``Residual``) or the correction is unknown.
    """
    if correction not in ("gg", "hf", None):
        raise ValueError(f"correction must be 'gg', 'hf' or None; got {correction!r}")
    if _missing(row.get("F")) or row.get("df_error") is None:
        raise ValueError(f"row {row.get('source')!r} has no F test to format")
    df1, df2, p = float(row["df"]), float(row["df_error"]), row.get("p")
    corrected = False
    if correction is not None:
        eps = row.get(f"eps_{correction}")
        if not _missing(eps) and eps < 1.0:
            df1, df2, p = df1 * eps, df2 * eps, row.get(f"p_{correction}")
            corrected = True
    text = f"F({_df(df1, corrected)}, {_df(df2, corrected)}) = {row['F']:.{digits}f}, {format_p(p)}"
    if not _missing(row.get("np2")):
        text += f", η²p = {no_leading_zero(row['np2'], digits)}"
    return text


def format_t(t: float, df: float, p: float, digits: int = 2) -> str:
    """APA t test: ``"t(9) = 2.31, p = .046"``.

    Parameters
    ----------
    t, df, p : float
    digits : int, default 2
        Decimals of t.

    Returns
    -------
    str
    """
    return f"t({_df(float(df), False)}) = {t:.{digits}f}, {format_p(p)}"


def format_chi2(chi2: float, df: float, p: float, w: float | None = None, digits: int = 2) -> str:
    """APA chi-square (e.g. Friedman): ``"χ²(2) = 2.33, p = .311, W = .11"``.

    Parameters
    ----------
    chi2, df, p : float
    w : float, optional
        Kendall's W, appended when given.
    digits : int, default 2

    Returns
    -------
    str
    """
    text = f"χ²({_df(float(df), False)}) = {chi2:.{digits}f}, {format_p(p)}"
    if not _missing(w):
        text += f", W = {no_leading_zero(w, digits)}"
    return text


def format_m_sd(mean: float | None, sd: float | None, digits: int = 2, signed: bool = False) -> str:
    """Mean (SD): ``"2.60 (0.12)"``; ``signed=True`` gives ``"+2.00 (0.00)"``.

    Parameters
    ----------
    mean, sd : float or None
        A missing SD (n < 2) prints as an en dash; a missing mean gives ``"–"``.
    digits : int, default 2
    signed : bool, default False
        Print a plus sign on positive means (Table 2 style).

    Returns
    -------
    str
    """
    if _missing(mean):
        return "–"
    m = f"{mean:+.{digits}f}" if signed else f"{mean:.{digits}f}"
    if m.startswith("-") and float(m) == 0.0:
        m = m.replace("-", "+" if signed else "", 1)
    s = "–" if _missing(sd) else f"{sd:.{digits}f}"
    return f"{m} ({s})"


def format_paired(test: Mapping[str, Any], digits: int = 2) -> str:
    """APA text of a paired comparison: ``"t(9) = 2.31, p = .046, d_z = 0.73, 95 % CI [0.02, 1.42]; Wilcoxon W = 7, p = .037"``.

    Parameters
    ----------
    test : mapping
        :meth:`app.analysis.PairedComparison.as_dict` (``t``, ``df``, ``p``, ``dz``,
        ``dz_ci``, ``ci``, ``w``, ``p_wilcoxon``, ``n``).
    digits : int, default 2
        Decimals of t and d_z.

    Returns
    -------
    str
        ``"no t test (n = 1)"`` where the t test is undefined; the Wilcoxon part only
        where it was run.

    Examples
    --------
    >>> format_paired({"n": 10, "t": 2.31, "df": 9, "p": 0.046, "dz": 0.73, "dz_ci": [0.02, 1.42],
    ...                "ci": 0.95, "w": 7.0, "p_wilcoxon": 0.037})
    't(9) = 2.31, p = .046, d_z = 0.73, 95 % CI [0.02, 1.42]; Wilcoxon W = 7, p = .037'
    """
    if _missing(test.get("t")):
        text = f"no t test (n = {test['n']})"
    else:
        text = format_t(test["t"], test["df"], test["p"], digits) + f", d_z = {test['dz']:.{digits}f}"
        ci = test.get("dz_ci")
        if ci is not None:
            level = round(100 * float(test.get("ci", 0.95)))
            text += f", {level} % CI [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]"
    if not _missing(test.get("w")):
        text += f"; Wilcoxon W = {test['w']:g}, {format_p(test['p_wilcoxon'])}"
    return text
