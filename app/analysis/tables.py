"""Summary tables of the chapter (Tables 2-7, Fig. 8 and Fig. 12) over plain records.

A record is a mapping with some of the keys ``subject``, ``m1_kg``, ``m2_kg`` (the
mass set of Experiment 1), ``mass_law`` (Experiment 2, e.g. ``"1.a"``), ``size``
(``"L"``, ``"M"``, ``"S"``), ``measure`` (e.g. ``"peak_load_force"``), ``criterion``
(the 7-point criteria), ``value`` and, for perceived weights, ``censored``.
A key absent from a record reads as None.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats

from .perceived_weight import summarize_perceived_weight

__all__ = [
    "CONDITION_KEYS",
    "CRITERIA",
    "G",
    "ManeuverabilityTable",
    "describe",
    "maneuverability_table",
    "perceived_weight_table",
    "measure_table",
    "compare_experiments",
    "criterion_scores",
    "force_excess",
    "force_excess_summary",
    "mass_label",
    "within_design",
]

#: Keys that identify a condition: mass law or mass set, and box size.
CONDITION_KEYS = ("mass_law", "m1_kg", "m2_kg", "size")
#: The six criteria of the 7-point ratings, in the chapter's order (Fig. 12).
CRITERIA = ("motion", "mobility", "stability", "safety", "naturalness", "ease of use")
#: Standard gravity used to turn kg into N (m/s^2).
G = 9.81


def _sort_key(value: Any) -> tuple:
    if value is None:
        return (2, "")
    if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool):
        return (0, float(value))
    return (1, str(value))


def _records(records: Iterable[Mapping[str, Any]], name: str = "records") -> list[Mapping]:
    out = list(records)
    for i, r in enumerate(out):
        if not isinstance(r, Mapping):
            raise ValueError(f"{name}[{i}] must be a mapping; got {type(r).__name__}")
    return out


def _number(value: Any, where: str) -> float | None:
    if value is None:
        return None
    if isinstance(value, (str, bytes, bool)):
        raise ValueError(f"{where}: value must be numeric; got {value!r}")
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: value must be numeric; got {value!r}") from None
    return None if math.isnan(out) else out


def _groups(records: Sequence[Mapping], keys: Sequence[str]) -> list[tuple[tuple, list]]:
    groups: dict[tuple, list] = {}
    for r in records:
        groups.setdefault(tuple(r.get(k) for k in keys), []).append(r)
    return sorted(groups.items(), key=lambda item: tuple(_sort_key(v) for v in item[0]))


def _present_keys(records: Sequence[Mapping], keys: Sequence[str]) -> list[str]:
    return [k for k in keys if any(r.get(k) is not None for r in records)]


def _mean_sd(values: Sequence[float]) -> tuple[int, float | None, float | None]:
    if len(values) < 64:
        # Small groups (the usual table cell): exactly rounded sums, no array overhead.
        return _small_mean_sd([float(v) for v in values])
    arr = np.asarray(values, dtype=float)
    n = int(arr.size)
    return n, (float(arr.mean()) if n else None), (float(arr.std(ddof=1)) if n > 1 else None)


def _small_mean_sd(values: list[float]) -> tuple[int, float | None, float | None]:
    n = len(values)
    if n == 0:
        return 0, None, None
    mean = math.fsum(values) / n
    if n == 1:
        return 1, mean, None
    return n, mean, math.sqrt(math.fsum((v - mean) ** 2 for v in values) / (n - 1))


def _filter(records: Sequence[Mapping], measure: str | None) -> list[Mapping]:
    return list(records) if measure is None else [r for r in records if r.get("measure") == measure]


def describe(
    records: Iterable[Mapping[str, Any]],
    by: Sequence[str] = (),
    value: str = "value",
) -> list[dict[str, Any]]:
    """Count, mean and sample SD of ``value`` per group.

    Parameters
    ----------
    records : iterable of mapping
    by : sequence of str
        Grouping keys; groups come out sorted (numbers, then text, then None).
    value : str, default "value"
        Key of the numeric value; records whose value is None or NaN are left out.

    Returns
    -------
    list of dict
        The ``by`` keys, then ``n``, ``mean`` and ``sd`` (``ddof=1``; None for n < 2,
        ``mean`` None for n = 0).

    Raises
    ------
    ValueError
        If a value is not numeric or a record is not a mapping.
    """
    recs = _records(records)
    by = [by] if isinstance(by, str) else list(by)
    rows = []
    for key, group in _groups(recs, by):
        values = []
        for r in group:
            v = r.get(value)
            if type(v) is float:  # the common case, checked without building an error text
                if v == v:
                    values.append(v)
            elif (v := _number(v, f"record with {dict(zip(by, key))}")) is not None:
                values.append(v)
        n, mean, sd = _mean_sd(values)
        rows.append({**dict(zip(by, key)), "n": n, "mean": mean, "sd": sd})
    return rows


@dataclass(frozen=True)
class ManeuverabilityTable:
    """Table 2: maneuverability per mass set and box size, ranked.

    Attributes
    ----------
    rows : list of dict
        Per size, best first: ``size``, ``m1_kg``, ``m2_kg``, ``n``, ``mean``, ``sd``,
        ``rank`` (1 = highest mean; tied means share the rank), ``sign``
        (``"positive"``, ``"negative"`` or ``"zero"``), ``optimum`` (bool).
    optimum : dict
        Size -> list of ``(m1_kg, m2_kg)`` with the highest mean (all of a tie).
    positive, negative : dict
        Size -> list of mass sets with a mean above / below zero.
    """

    rows: list[dict[str, Any]]
    optimum: dict[Any, list[tuple]]
    positive: dict[Any, list[tuple]]
    negative: dict[Any, list[tuple]]


def maneuverability_table(
    records: Iterable[Mapping[str, Any]], measure: str | None = None, value: str = "value"
) -> ManeuverabilityTable:
    """Table 2: mean (SD) and n of the 5-point maneuverability score per mass set.

    Parameters
    ----------
    records : iterable of mapping
        With ``m1_kg``, ``m2_kg``, ``size`` and ``value`` (the score).
    measure : str, optional
        Keep only records whose ``measure`` equals this (e.g. ``"maneuverability"``).
    value : str, default "value"

    Returns
    -------
    ManeuverabilityTable
        Within each size the sets are ranked by mean (ties: smaller SD, then m2, m1
        listed first, rank shared); the optimum is every set at the top mean.
    """
    recs = _filter(_records(records), measure)
    cells = describe(recs, by=["size", "m1_kg", "m2_kg"], value=value)
    rows, optimum, positive, negative = [], {}, {}, {}
    for size in sorted({c["size"] for c in cells}, key=_sort_key):
        group = [c for c in cells if c["size"] == size and c["mean"] is not None]
        group.sort(
            key=lambda c: (
                -c["mean"],
                c["sd"] if c["sd"] is not None else math.inf,
                _sort_key(c["m2_kg"]),
                _sort_key(c["m1_kg"]),
            )
        )
        top = group[0]["mean"] if group else None
        for c in group:
            rank = 1 + sum(1 for o in group if o["mean"] > c["mean"])
            sign = "positive" if c["mean"] > 0 else "negative" if c["mean"] < 0 else "zero"
            rows.append({**c, "rank": rank, "sign": sign, "optimum": c["mean"] == top})
        key = lambda c: (c["m1_kg"], c["m2_kg"])  # noqa: E731
        optimum[size] = [key(c) for c in group if c["mean"] == top]
        positive[size] = [key(c) for c in group if c["mean"] > 0]
        negative[size] = [key(c) for c in group if c["mean"] < 0]
    return ManeuverabilityTable(rows=rows, optimum=optimum, positive=positive, negative=negative)


def perceived_weight_table(
    records: Iterable[Mapping[str, Any]], measure: str | None = None, g: float = G
) -> list[dict[str, Any]]:
    """Perceived weight per box size per condition, in kg, N and % of m2 g (Fig. 8).

    Parameters
    ----------
    records : iterable of mapping
        Per trial: condition keys (``size`` and ``m1_kg``/``m2_kg`` or ``mass_law``),
        ``value`` (or ``value_kg``) in kg, and ``censored`` (None, "below", "above").
    measure : str, optional
        Keep only records whose ``measure`` equals this.
    g : float, default 9.81

    Returns
    -------
    list of dict
        Condition keys, ``n`` (uncensored), ``n_below``, ``n_above``, ``mean_kg``,
        ``sd_kg``, ``mean_N``, ``sd_N``, ``m2g_N`` and ``pct_of_m2g`` (mean over m2 g,
        in %; None without a single ``m2_kg`` in the group). Censored values are
        counted, never averaged.
    """
    recs = _filter(_records(records), measure)
    keys = _present_keys(recs, CONDITION_KEYS)
    rows = []
    for key, group in _groups(recs, keys):
        summary = summarize_perceived_weight(group)
        m2 = {r.get("m2_kg") for r in group}
        m2_kg = _number(m2.pop(), "m2_kg") if len(m2) == 1 else None
        mean_n = None if summary.mean_kg is None else summary.mean_kg * g
        m2g = None if m2_kg is None else m2_kg * g
        rows.append(
            {
                **dict(zip(keys, key)),
                **summary.as_dict(),
                "mean_N": mean_n,
                "sd_N": None if summary.sd_kg is None else summary.sd_kg * g,
                "m2g_N": m2g,
                "pct_of_m2g": None if mean_n is None or not m2g else 100.0 * mean_n / m2g,
            }
        )
    return rows


def measure_table(records: Iterable[Mapping[str, Any]], measure: str, value: str = "value") -> list[dict[str, Any]]:
    """Mean (SD) and n of one measure per condition (Tables 3-7).

    Parameters
    ----------
    records : iterable of mapping
        Per trial, with ``measure``, ``value`` and the condition keys.
    measure : str
        E.g. ``"peak_load_force"``, ``"peak_velocity"``, ``"peak_acceleration"``.
    value : str, default "value"

    Returns
    -------
    list of dict
        The condition keys present in the records, ``n``, ``mean``, ``sd``. Several
        trials of one subject count as separate values; average them first for
        subject-level tables.
    """
    recs = _filter(_records(records), measure)
    return describe(recs, by=_present_keys(recs, CONDITION_KEYS), value=value)


def _subject_means(records: Sequence[Mapping], keys: Sequence[str], value: str) -> dict:
    """(condition key tuple) -> {subject: mean value}."""
    out: dict[tuple, dict[Any, list[float]]] = {}
    for r in records:
        v = _number(r.get(value), f"record of subject {r.get('subject')!r}")
        if v is None:
            continue
        if r.get("subject") is None:
            raise ValueError("paired comparisons need a 'subject' in every record")
        out.setdefault(tuple(r.get(k) for k in keys), {}).setdefault(r["subject"], []).append(v)
    return {k: {s: float(np.mean(v)) for s, v in subj.items()} for k, subj in out.items()}


def compare_experiments(
    records_exp1: Iterable[Mapping[str, Any]],
    records_exp2: Iterable[Mapping[str, Any]],
    measure: str,
    pairs: Sequence[tuple[tuple[float, float], str]],
    value: str = "value",
) -> list[dict[str, Any]]:
    """Change of a measure from Experiment 1 (mass sets) to Experiment 2 (mass laws).

    Parameters
    ----------
    records_exp1 : iterable of mapping
        Experiment 1 trials with ``subject``, ``m1_kg``, ``m2_kg``, ``size``, ``measure``,
        ``value``.
    records_exp2 : iterable of mapping
        Experiment 2 trials with ``subject``, ``mass_law``, ``size``, ``measure``,
        ``value``.
    measure : str
        E.g. ``"peak_load_force"`` (Tables 3 vs 6) or ``"peak_acceleration"`` (5 vs 7).
    pairs : sequence of ((m1_kg, m2_kg), mass_law)
        Which mass set each law is compared with, e.g.
        ``[((0.5, 0.03), "1.a"), ((1.0, 0.03), "2.a")]``.
    value : str, default "value"

    Returns
    -------
    list of dict
        Per pair and size: ``m1_kg``, ``m2_kg``, ``mass_law``, ``size``; ``n1``,
        ``mean1``, ``sd1`` and ``n2``, ``mean2``, ``sd2`` over subject means;
        ``change_pct`` = 100 (mean2 - mean1) / mean1; and over the subjects present in
        both: ``n_paired``, ``mean_diff`` (exp2 - exp1), ``t``, ``df``, ``p``
        (two-sided paired t; None with fewer than 2 pairs).
    """
    exp1 = _filter(_records(records_exp1, "records_exp1"), measure)
    exp2 = _filter(_records(records_exp2, "records_exp2"), measure)
    by1 = _subject_means(exp1, ("m1_kg", "m2_kg", "size"), value)
    by2 = _subject_means(exp2, ("mass_law", "size"), value)
    rows = []
    for (m1, m2), law in pairs:
        sizes = {k[2] for k in by1 if _close(k[0], m1) and _close(k[1], m2)}
        sizes |= {k[1] for k in by2 if k[0] == law}
        for size in sorted(sizes, key=_sort_key):
            s1 = next((v for k, v in by1.items() if _close(k[0], m1) and _close(k[1], m2) and k[2] == size), {})
            s2 = by2.get((law, size), {})
            n1, mean1, sd1 = _mean_sd(list(s1.values()))
            n2, mean2, sd2 = _mean_sd(list(s2.values()))
            both = [s for s in s1 if s in s2]
            d = np.array([s2[s] - s1[s] for s in both])
            t = p = df = None
            if d.size >= 2:
                df = int(d.size - 1)
                res = stats.ttest_rel([s2[s] for s in both], [s1[s] for s in both])
                t, p = float(res.statistic), float(res.pvalue)
            rows.append(
                {
                    "m1_kg": m1,
                    "m2_kg": m2,
                    "mass_law": law,
                    "size": size,
                    "n1": n1,
                    "mean1": mean1,
                    "sd1": sd1,
                    "n2": n2,
                    "mean2": mean2,
                    "sd2": sd2,
                    "change_pct": (
                        100.0 * (mean2 - mean1) / mean1 if mean1 not in (None, 0.0) and mean2 is not None else None
                    ),
                    "n_paired": int(d.size),
                    "mean_diff": float(d.mean()) if d.size else None,
                    "t": t,
                    "df": df,
                    "p": p,
                }
            )
    return rows


def _close(a: Any, b: Any) -> bool:
    try:
        return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=1e-12)
    except (TypeError, ValueError):
        return a == b


def criterion_scores(
    records: Iterable[Mapping[str, Any]], measure: str | None = None, value: str = "value"
) -> list[dict[str, Any]]:
    """Mean 7-point score per criterion per condition (Fig. 12).

    Parameters
    ----------
    records : iterable of mapping
        With ``criterion``, the condition keys and ``value`` (-3..+3).
    measure : str, optional
        Keep only records whose ``measure`` equals this.
    value : str, default "value"

    Returns
    -------
    list of dict
        ``criterion``, condition keys, ``n``, ``mean``, ``sd``; criteria in the order
        of :data:`CRITERIA`, others after them alphabetically.
    """
    recs = _filter(_records(records), measure)
    keys = _present_keys(recs, CONDITION_KEYS)
    rows = describe(recs, by=["criterion", *keys], value=value)
    order = {c: i for i, c in enumerate(CRITERIA)}
    return sorted(rows, key=lambda r: (order.get(r["criterion"], len(order)), _sort_key(r["criterion"])))


def force_excess(
    records: Iterable[Mapping[str, Any]],
    force_measure: str = "peak_load_force",
    weight_measure: str = "perceived_weight",
    value: str = "value",
    g: float = G,
) -> list[dict[str, Any]]:
    """Excess of peak load force over perceived weight, per subject and condition (N).

    Parameters
    ----------
    records : iterable of mapping
        Trials with ``subject``, condition keys, ``measure`` and ``value``: peak load
        force in N and perceived weight in kg (with ``censored``).
    force_measure, weight_measure : str
        The two measures' names.
    value : str, default "value"
    g : float, default 9.81

    Returns
    -------
    list of dict
        ``subject``, condition keys, ``plf_N`` (mean over trials), ``perceived_kg``,
        ``perceived_N``, ``excess_N`` = plf_N - perceived_N, and ``censored``: a
        censored perceived weight gives ``excess_N`` None with the censoring named;
        subject x conditions lacking either measure are left out.
    """
    recs = _records(records)
    force = [r for r in recs if r.get("measure") == force_measure]
    weight = [r for r in recs if r.get("measure") == weight_measure]
    keys = ["subject", *_present_keys(force + weight, CONDITION_KEYS)]
    plf = {k: [_number(r.get(value), f"{force_measure} of {k}") for r in grp] for k, grp in _groups(force, keys)}
    rows = []
    for key, grp in _groups(weight, keys):
        forces = [f for f in plf.get(key, []) if f is not None]
        if not forces:
            continue
        summary = summarize_perceived_weight({"value_kg": r.get(value), "censored": r.get("censored")} for r in grp)
        plf_n = float(np.mean(forces))
        censored = None
        if summary.n == 0:
            censored = "below" if summary.n_below >= summary.n_above else "above"
        perceived_kg = summary.mean_kg
        rows.append(
            {
                **dict(zip(keys, key)),
                "plf_N": plf_n,
                "perceived_kg": perceived_kg,
                "perceived_N": None if perceived_kg is None else perceived_kg * g,
                "excess_N": None if perceived_kg is None else plf_n - perceived_kg * g,
                "censored": censored,
            }
        )
    return rows


def force_excess_summary(rows: Iterable[Mapping[str, Any]], by: Sequence[str] = CONDITION_KEYS) -> list[dict[str, Any]]:
    """Cohort means of :func:`force_excess` rows per condition, both sides over the same subjects.

    PLF, perceived weight and their difference are averaged over the subjects whose
    perceived weight is uncensored, so ``excess_N`` is exactly ``plf_N - perceived_N``;
    censored subjects are counted, never mixed into one side only.

    Parameters
    ----------
    rows : iterable of mapping
        Rows of :func:`force_excess`.
    by : sequence of str, default CONDITION_KEYS
        Condition keys to group by (those absent from every row are dropped).

    Returns
    -------
    list of dict
        The ``by`` keys, ``n`` (subjects averaged), ``mean``/``sd`` of ``excess_N``,
        ``plf_N``, ``perceived_N``, ``excess_N`` (means) and ``n_censored``.
    """
    rows = _records(rows, "rows")
    keys = _present_keys(rows, list(by))
    out = []
    for key, group in _groups(rows, keys):
        paired = [r for r in group if r.get("excess_N") is not None]
        n, mean, sd = _mean_sd([float(r["excess_N"]) for r in paired])
        plf = _mean_sd([float(r["plf_N"]) for r in paired])[1]
        perceived = _mean_sd([float(r["perceived_N"]) for r in paired])[1]
        out.append(
            {
                **dict(zip(keys, key)),
                "n": n,
                "mean": mean,
                "sd": sd,
                "plf_N": plf,
                "perceived_N": perceived,
                "excess_N": mean,
                "n_censored": sum(1 for r in group if r.get("censored")),
            }
        )
    return out


def mass_label(r: Mapping[str, Any]) -> str:
    """A mass condition as one label: ``m1=…, m2=…`` for a mass set, else the law's name."""
    if r.get("mass_law") == "constant":
        return f"m1={r.get('m1_kg')}, m2={r.get('m2_kg')}"
    return str(r.get("mass_law"))


def within_design(records: list[dict[str, Any]]) -> tuple[list[dict[str, Any]], list[str]]:
    """The within factors of a measure, and the records with a ``mass`` column when needed.

    Mass factors that vary and are fully crossed (Experiment 1's m1 × m2) stay separate
    factors; otherwise (a mass law that sets m1, or an incomplete grid) the mass condition
    is one factor, ``mass``.

    Parameters
    ----------
    records : list of dict
        Observations of one measure (``mass_law``, ``m1_kg``, ``m2_kg``, ``size``, …).

    Returns
    -------
    (records, within) : tuple of (list of dict, list of str)
        The records (with a ``mass`` column when the masses form one factor) and the
        names of the within factors.
    """
    varying = [k for k in ("mass_law", "m1_kg", "m2_kg") if len({r.get(k) for r in records}) >= 2]
    within = []
    if varying:
        cells = {tuple(r.get(k) for k in varying) for r in records}
        product = math.prod(len({r.get(k) for r in records}) for k in varying)
        if len(cells) == product:
            within = varying
        else:
            records = [{**r, "mass": mass_label(r)} for r in records]
            within = ["mass"]
    if len({r.get("size") for r in records}) >= 2:
        within.append("size")
    return records, within
