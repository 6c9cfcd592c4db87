"""Perceived weight from the descending series of reference weights, and its summary."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.protocols.instruments import series_outcome

__all__ = [
    "SeriesEstimate",
    "PerceivedWeightSummary",
    "series_estimate",
    "summarize_perceived_weight",
    "JUDGEMENTS",
    "CENSORED",
]

#: Judgements of the power-assisted object against one reference weight.
JUDGEMENTS = ("lighter", "same", "heavier")
#: Values of ``censored``: inside the range, or out of it below / above.
CENSORED = (None, "below", "above")


@dataclass(frozen=True)
class SeriesEstimate:
    """Perceived weight from one descending series.

    Attributes
    ----------
    value_kg : float or None
        The estimate; None when censored.
    censored : {None, "below", "above"}
        ``"below"``: lighter than every reference; ``"above"``: heavier than the first.
    stop_index : int or None
        Index of the reference at which the series stopped; None if it ran out.
    """

    value_kg: float | None
    censored: str | None
    stop_index: int | None


def series_estimate(references_desc: Sequence[float], judgements: Sequence[str]) -> SeriesEstimate:
    """Perceived weight from the chapter's descending series of reference weights.

    The references (e.g. 0.10, 0.09, ... 0.01 kg) are presented heaviest first; each
    judgement says how the power-assisted object felt against that reference. The
    series stops at the first ``"same"`` or ``"heavier"``.

    Parameters
    ----------
    references_desc : sequence of float
        Reference weights in kg, strictly descending, in presentation order.
    judgements : sequence of {"lighter", "same", "heavier"}
        The object against each presented reference, in the same order (case does not
        matter). Judgements after the stopping one are ignored.

    Returns
    -------
    SeriesEstimate
        ``"same"`` at reference i: that reference. ``"heavier"`` at i > 0: the midpoint
        of reference i and reference i - 1. ``"heavier"`` at the first reference:
        censored ``"above"``. ``"lighter"`` at every reference: censored ``"below"``
        (not the lightest reference).

    Raises
    ------
    ValueError
        If the references are not strictly descending positive numbers, a judgement is
        not one of :data:`JUDGEMENTS`, there are more judgements than references, or
        the series ends early without a stop.

    Examples
    --------
    >>> refs = [0.10, 0.09, 0.08, 0.07, 0.06, 0.05, 0.04, 0.03, 0.02, 0.01]
    >>> series_estimate(refs, ["lighter"] * 5 + ["same"]).value_kg
    0.05
    >>> round(series_estimate(refs, ["lighter"] * 5 + ["heavier"]).value_kg, 3)
    0.055
    """
    refs = np.asarray(references_desc, dtype=float)
    if refs.ndim != 1 or refs.size == 0:
        raise ValueError("references_desc must be a non-empty sequence of weights in kg")
    if not np.isfinite(refs).all() or (refs <= 0).any():
        raise ValueError("references_desc must hold positive weights in kg")
    if refs.size > 1 and not (np.diff(refs) < 0).all():
        raise ValueError(f"references_desc must be strictly descending; got {refs.tolist()}")
    marks = []
    for i, j in enumerate(judgements):
        mark = j.strip().lower() if isinstance(j, str) else j
        if mark not in JUDGEMENTS:
            raise ValueError(f"judgement {i} must be one of {JUDGEMENTS}; got {j!r}")
        marks.append(mark)
        if mark != "lighter":
            break  # judgements after the stopping one are ignored
    if len(marks) > refs.size:
        raise ValueError(f"{len(marks)} judgements for {refs.size} references; one judgement per reference")
    # The stopping rule has one implementation, the protocol's (it drives the tablet's
    # prompts); this function adds the analysis' input checks and its result type.

    outcome = series_outcome(refs.tolist(), marks)
    if not outcome.done:
        raise ValueError(
            f"the series ended after {len(marks)} of {refs.size} references without a 'same' or 'heavier' judgement"
        )
    stop = None if outcome.censored == "below" else outcome.steps - 1
    value = None if outcome.estimate_kg is None else float(outcome.estimate_kg)
    return SeriesEstimate(value, outcome.censored, stop)


@dataclass(frozen=True)
class PerceivedWeightSummary:
    """Perceived weights of one group, censored values counted apart.

    Attributes
    ----------
    n : int
        Uncensored values (those in ``mean_kg`` and ``sd_kg``).
    mean_kg, sd_kg : float or None
        Over the uncensored values; ``sd_kg`` is the sample SD (None for n < 2).
    n_below, n_above : int
        Values censored below / above the reference range.
    n_total : int
    """

    n: int
    mean_kg: float | None
    sd_kg: float | None
    n_below: int
    n_above: int
    n_total: int

    def as_dict(self) -> dict[str, Any]:
        """Fields as a plain dict."""
        return dict(
            n=self.n,
            mean_kg=self.mean_kg,
            sd_kg=self.sd_kg,
            n_below=self.n_below,
            n_above=self.n_above,
            n_total=self.n_total,
        )


def _observation(obs: Any, i: int) -> tuple[float | None, str | None]:
    if isinstance(obs, SeriesEstimate):
        return obs.value_kg, obs.censored
    if isinstance(obs, Mapping):
        censored = obs.get("censored")
        value = obs.get("value_kg", obs.get("value"))
    elif obs is None:
        raise ValueError(f"observation {i} is None; pass a censored observation instead")
    else:
        censored, value = None, obs
    if censored not in CENSORED:
        raise ValueError(f"observation {i}: censored must be one of {CENSORED}; got {censored!r}")
    if censored is None:
        if value is None or isinstance(value, (str, bool)):
            raise ValueError(f"observation {i} has no numeric value_kg and is not censored")
        value = float(value)
        if not np.isfinite(value):
            raise ValueError(f"observation {i} has a non-finite value_kg {value}")
    return value, censored


def summarize_perceived_weight(observations: Iterable[Any]) -> PerceivedWeightSummary:
    """Mean, SD and n of perceived weights, with censored values counted, not averaged.

    Parameters
    ----------
    observations : iterable
        :class:`SeriesEstimate` objects, mappings with ``value_kg`` (or ``value``) and
        ``censored`` (None, "below" or "above"), or plain numbers (uncensored kg).

    Returns
    -------
    PerceivedWeightSummary

    Raises
    ------
    ValueError
        For an uncensored observation without a finite value or an unknown censoring.
    """
    values, below, above = [], 0, 0
    for i, obs in enumerate(observations):
        value, censored = _observation(obs, i)
        if censored == "below":
            below += 1
        elif censored == "above":
            above += 1
        else:
            values.append(value)
    n = len(values)
    mean = math.fsum(values) / n if n else None
    return PerceivedWeightSummary(
        n=n,
        mean_kg=mean,
        sd_kg=math.sqrt(math.fsum((v - mean) ** 2 for v in values) / (n - 1)) if n > 1 else None,
        n_below=below,
        n_above=above,
        n_total=n + below + above,
    )
