"""The method of limits: ascending and descending series over a list of levels."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

from .base import (
    LIMITS_ANSWERS,
    YES_NO_ANSWERS,
    IntervalSchedule,
    Presentation,
    ProcedureError,
    Record,
    State,
    Trial,
    rng_for,
)
from .base import comparison_heavier as _heavier

__all__ = ["LimitsParams", "SeriesResult", "LimitsState", "replay_limits"]


@dataclass(frozen=True)
class LimitsParams:
    """Series of comparisons that step through a list of levels until the judgement changes.

    Parameters
    ----------
    levels : tuple of float
        The comparison levels (e.g. reference weights in kg), any order; distinct.
    series : int, default 4
        How many series.
    first : {"descending", "ascending"}, default "descending"
        Direction of the first series.
    alternate : bool, default True
        Alternate the direction from series to series (else every series runs like
        the first).
    allow_same : bool, default False
        Accept "same" (a yes/no task only).
    presentation : {"yes_no", "two_interval"}, default "yes_no"

    Notes
    -----
    A descending series starts at the heaviest level, where the box feels lighter than
    the reference, and steps down; it stops at the first "same" (estimate: that level)
    or "heavier" (the midpoint of that level and the one before). "heavier" at the
    first level is censored above, "lighter" to the end censored below. An ascending
    series mirrors it from the lightest level. The chapter's procedure is one
    descending series with ``allow_same``: ``LimitsParams(refs, series=1,
    allow_same=True)`` gives exactly :func:`app.protocols.series_outcome`.
    """

    levels: tuple[float, ...]
    series: int = 4
    first: Literal["descending", "ascending"] = "descending"
    alternate: bool = True
    allow_same: bool = False
    presentation: Presentation = "yes_no"

    def __post_init__(self) -> None:
        problems = []
        if len(self.levels) < 2 or len(set(self.levels)) != len(self.levels):
            problems.append("levels must hold at least 2 distinct values")
        if not all(math.isfinite(v) for v in self.levels):
            problems.append("levels must be finite")
        if self.series < 1:
            problems.append("series must be >= 1")
        if self.first not in ("descending", "ascending"):
            problems.append("first must be 'descending' or 'ascending'")
        if self.allow_same and self.presentation == "two_interval":
            problems.append("allow_same applies to yes/no comparisons only")
        if problems:
            raise ProcedureError("; ".join(problems))

    def direction(self, series: int) -> str:
        """Direction of series ``series`` (0-based).

        Parameters
        ----------
        series : int

        Returns
        -------
        str
        """
        if not self.alternate or series % 2 == 0:
            return self.first
        return "ascending" if self.first == "descending" else "descending"


@dataclass(frozen=True)
class SeriesResult:
    """One finished series: its direction, estimate (None if censored) and censoring."""

    direction: str
    estimate: float | None
    censored: Literal["below", "above"] | None
    steps: int


@dataclass(frozen=True)
class LimitsState(State):
    """A method-of-limits run after the answers so far.

    Attributes
    ----------
    series_results : tuple of SeriesResult
        The finished series.
    """

    series_results: tuple[SeriesResult, ...] = field(default=())

    @property
    def threshold(self) -> dict[str, float | None]:
        """``{"main": mean of the uncensored series estimates}`` (None without one)."""
        values = [s.estimate for s in self.series_results if s.estimate is not None]
        return {"main": math.fsum(values) / len(values) if values else None}

    @property
    def reversals(self) -> dict[str, tuple[float, ...]]:
        """The transition point of each uncensored series."""
        return {"main": tuple(s.estimate for s in self.series_results if s.estimate is not None)}

    def answer(self, response: str) -> LimitsState:
        """The state after one more answer (pure).

        Parameters
        ----------
        response : str

        Returns
        -------
        LimitsState
        """
        return replay_limits(self.params, self.seed, (*self.answers, response))


def replay_limits(params: LimitsParams, seed: int, answers: Sequence[str]) -> LimitsState:
    """A method-of-limits run's state after ``answers``.

    Parameters
    ----------
    params : LimitsParams
    seed : int
        Draws the intervals of a two-interval run.
    answers : sequence of str
        Yes/no: the box against the reference; two-interval: "first"/"second".

    Returns
    -------
    LimitsState
    """
    if not isinstance(params, LimitsParams):
        raise ProcedureError(f"replay_limits takes LimitsParams; got {type(params).__name__}")
    levels = sorted(params.levels)
    allowed = LIMITS_ANSWERS if params.allow_same else YES_NO_ANSWERS
    schedule = IntervalSchedule(rng_for(seed, 1, 0))
    results: list[SeriesResult] = []
    records: list[Record] = []
    series, step = 0, 0

    def trial_at(index: int) -> Trial | None:
        if series >= params.series:
            return None
        descending = params.direction(series) == "descending"
        position = len(levels) - 1 - step if descending else step
        interval = schedule.next() if params.presentation == "two_interval" else None
        return Trial(index, "main", levels[position], interval, position, series)

    trial = trial_at(0)
    for i, response in enumerate(answers):
        if trial is None:
            raise ProcedureError(f"answer {i} comes after the last series")
        heavier = _heavier(trial, response, params.presentation, allowed)
        records.append(Record(trial, response, heavier))
        descending = params.direction(series) == "descending"
        # The series runs while the comparison keeps its side: heavier going down,
        # lighter going up.
        keeps_side = heavier is True if descending else heavier is False
        done = None
        if not keeps_side:
            if heavier is None:
                done = SeriesResult(params.direction(series), trial.level, None, step + 1)
            elif step == 0:
                done = SeriesResult(params.direction(series), None, "above" if descending else "below", 1)
            else:
                before = levels[trial.level_index + (1 if descending else -1)]
                done = SeriesResult(params.direction(series), (before + trial.level) / 2, None, step + 1)
        elif step == len(levels) - 1:
            done = SeriesResult(params.direction(series), None, "below" if descending else "above", step + 1)
        if done is not None:
            results.append(done)
            series, step = series + 1, 0
        else:
            step += 1
        trial = trial_at(i + 1)
    return LimitsState(
        params=params,
        seed=seed,
        answers=tuple(answers),
        records=tuple(records),
        upcoming=trial,
        series_results=tuple(results),
    )
