"""Adaptive tracks of one subject × condition turned into the report's psychometric row."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from .psychometric import fit_psychometric, pool_trials

__all__ = ["PSYCHOMETRIC_ROW_KEYS", "psychometric_row", "track_reversals"]

#: Keys of :func:`psychometric_row`'s result, in display order.
PSYCHOMETRIC_ROW_KEYS = (
    "subject",
    "condition",
    "method",
    "pse",
    "jnd",
    "weber",
    "pse_ci",
    "jnd_ci",
    "lapse",
    "status",
    "n_trials",
    "tracks",
    "pse_reversals",
    "jnd_reversals",
    "weber_reversals",
    "notes",
)


def track_reversals(levels: Sequence[float]) -> list[float]:
    """The levels at which a track turned: where its level sequence changes direction.

    A trial that repeats the level (no step yet, or a step held at a bound) keeps the
    direction. With the track's level after its last answer appended (the procedure's
    ``TrackSummary.level``) this is :class:`app.procedures.StaircaseState`'s reversal
    list, except when a track starts on a bound of its range and its first step is held
    there; without it, a reversal made by the last answer is not seen.

    Parameters
    ----------
    levels : sequence of float
        The track's level at each trial, in order (and its next level, if known).

    Returns
    -------
    list of float

    Examples
    --------
    >>> track_reversals([5, 4, 3, 3, 4, 5, 4])
    [3.0, 5.0]
    """
    x = [float(v) for v in levels]
    out: list[float] = []
    direction = 0
    for prev, cur in zip(x, x[1:]):
        if cur == prev:
            continue
        step = 1 if cur > prev else -1
        if direction and step != direction:
            out.append(prev)
        direction = step
    return out


def _mean_of_last(values: Sequence[float], k: int, scale: str) -> float | None:
    if len(values) < k:
        return None
    last = values[-k:]
    if scale == "log":
        return math.exp(math.fsum(math.log(v) for v in last) / k)
    return math.fsum(last) / k


def _listed(interval: tuple[float | None, float | None] | None) -> list[float | None] | None:
    return None if interval is None else list(interval)


def psychometric_row(
    subject: Any,
    condition: str,
    method: str,
    tracks: Mapping[str, Sequence[tuple[float, bool]]],
    *,
    reversal_pair: tuple[str, str] | None = None,
    thresholds: Mapping[str, float | None] | None = None,
    final_levels: Mapping[str, float] | None = None,
    threshold_reversals: int = 6,
    scale: str = "linear",
    model: str = "logistic",
    ci: float = 0.95,
) -> dict[str, Any]:
    """The analysis row of one subject × condition from its adaptive tracks.

    The PSE, JND, their intervals, the Weber fraction and the lapse rate come from one
    psychometric function fitted to every trial of every track (:func:`pool_trials`,
    :func:`fit_psychometric` with guess 0 and equal lapses: P(comparison heavier)
    against the comparison level). With a 25 % / 75 % pair of tracks the reversal
    estimate is given beside it: PSE = the mean of the two thresholds, JND = half
    their distance.

    Parameters
    ----------
    subject : str or int
    condition : str
        The condition key.
    method : str
        ``"staircase"``, ``"quest"``, ``"method_of_limits"``, ``"constant_stimuli"``...
    tracks : mapping of str to sequence of (level, heavier)
        Each track's trials in order: the comparison level and whether the comparison
        was judged heavier (``app.protocols.AdaptiveRun.records``: ``trial.level``,
        ``heavier``; None, a "same" answer, is left out of the fit). A single-track
        method has one track.
    reversal_pair : (str, str), optional
        The tracks aimed at 25 % and at 75 % "heavier", e.g. ``("p25", "p75")``.
    thresholds : mapping of str to float, optional
        Each track's threshold as its procedure computed it
        (``StaircaseState.threshold``), the preferred source. Without it, the mean of
        the last ``threshold_reversals`` reversals of :func:`track_reversals` (geometric
        on the log scale) over the track's levels followed by ``final_levels[name]``.
    final_levels : mapping of str to float, optional
        Each track's level after its last answer (``StaircaseState.tracks[name].level``),
        so that a reversal made by the last answer counts.
    threshold_reversals : int, default 6
    scale : {"linear", "log"}, default "linear"
        The staircase's scale (for the mean of the reversals).
    model : {"logistic", "cumnormal", "weibull"}, default "logistic"
    ci : float, default 0.95

    Returns
    -------
    dict
        The keys of :data:`PSYCHOMETRIC_ROW_KEYS`: ``subject, condition, method, pse,
        jnd, weber, pse_ci, jnd_ci, lapse, status, n_trials`` (the pooled fit;
        intervals as ``[low, high]`` lists, a side None where open), ``tracks`` (trials
        per track), ``pse_reversals, jnd_reversals, weber_reversals`` (None without a
        pair) and ``notes``. ``status`` is the fit's, or ``"no_data"`` with fewer than 2
        distinct levels; it never raises for the data's sake.

    Raises
    ------
    ValueError
        A reversal pair naming an unknown track, a scale other than linear/log, or
        ``threshold_reversals < 1``.

    Examples
    --------
    >>> p75 = [(0.034, True), (0.032, True), (0.030, False), (0.032, True),
    ...        (0.030, True), (0.028, False), (0.030, False), (0.032, True)]
    >>> p25 = [(0.024, False), (0.026, False), (0.028, True), (0.026, False),
    ...        (0.028, False), (0.030, True), (0.028, False), (0.030, False)]
    >>> row = psychometric_row("S01", "m1=0.5|m2=0.03|size=large", "staircase",
    ...                        {"p25": p25, "p75": p75}, reversal_pair=("p25", "p75"),
    ...                        threshold_reversals=2)
    >>> row["status"], row["n_trials"], round(row["pse"], 4), round(row["pse_reversals"], 4)
    ('ok', 16, 0.0298, 0.0295)
    """
    if scale not in ("linear", "log"):
        raise ValueError(f"scale must be 'linear' or 'log'; got {scale!r}")
    if threshold_reversals < 1:
        raise ValueError(f"threshold_reversals must be >= 1; got {threshold_reversals!r}")
    if reversal_pair is not None:
        unknown = [name for name in reversal_pair if name not in tracks]
        if unknown or len(reversal_pair) != 2:
            raise ValueError(f"reversal_pair must name two of the tracks {sorted(tracks)}; got {reversal_pair!r}")
    notes: list[str] = []
    levels, heavier = [], []
    for trials in tracks.values():
        for level, judged in trials:
            if judged is None:  # a "same" answer says nothing of the comparison's side
                continue
            levels.append(float(level))
            heavier.append(bool(judged))
    row: dict[str, Any] = dict.fromkeys(PSYCHOMETRIC_ROW_KEYS)
    row.update(
        subject=subject,
        condition=condition,
        method=method,
        n_trials=sum(len(trials) for trials in tracks.values()),
        tracks={name: len(trials) for name, trials in tracks.items()},
        notes=notes,
    )
    if len(set(levels)) >= 2:
        fit = fit_psychometric(*pool_trials(levels, heavier), model=model, n_boot=0, ci=ci)
        row.update(
            pse=fit.pse,
            jnd=fit.jnd,
            weber=fit.weber,
            pse_ci=_listed(fit.pse_ci),
            jnd_ci=_listed(fit.jnd_ci),
            lapse=fit.lapse,
            status=fit.status,
        )
        notes.extend(fit.notes)
    else:
        row["status"] = "no_data"
        notes.append("Fewer than 2 distinct levels: no psychometric function can be fitted.")
    if reversal_pair is not None:
        found = []
        for name in reversal_pair:
            if thresholds is not None and name in thresholds:
                found.append(thresholds[name])
            else:
                levels_of = [level for level, _ in tracks[name]]
                if final_levels is not None and name in final_levels:
                    levels_of.append(final_levels[name])
                reversals = track_reversals(levels_of)
                found.append(_mean_of_last(reversals, threshold_reversals, scale))
        low, high = found
        if low is None or high is None:
            notes.append("A track of the 25/75 % pair has too few reversals for a threshold: no reversal estimate.")
        else:
            row["pse_reversals"] = (low + high) / 2.0
            row["jnd_reversals"] = (high - low) / 2.0
            if row["pse_reversals"] > 0:
                row["weber_reversals"] = row["jnd_reversals"] / row["pse_reversals"]
    return row
