"""The interface every adaptive procedure implements: parameters, trials, answers, a replayed state."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

__all__ = [
    "Presentation",
    "YES_NO_ANSWERS",
    "LIMITS_ANSWERS",
    "TWO_INTERVAL_ANSWERS",
    "Trial",
    "Record",
    "State",
    "ProcedureError",
    "comparison_heavier",
    "rng_for",
    "IntervalSchedule",
]

#: "yes_no": one comparison against the standard per trial (a physical reference pushed
#: after the box). "two_interval": two rendered lifts per trial, the standard and the
#: comparison in an order the procedure draws.
Presentation = Literal["yes_no", "two_interval"]
#: The box (the standard) judged against the reference: the tablet's words.
YES_NO_ANSWERS = ("heavier", "lighter")
#: The method of limits may also accept "same".
LIMITS_ANSWERS = ("heavier", "same", "lighter")
#: Which lift felt heavier.
TWO_INTERVAL_ANSWERS = ("first", "second")


class ProcedureError(ValueError):
    """Bad parameters or an answer that does not fit the procedure's next trial."""


@dataclass(frozen=True)
class Trial:
    """What to present next.

    Attributes
    ----------
    index : int
        0-based trial number within the procedure.
    track : str
        The track (staircase) this trial belongs to; ``"main"`` for single-track methods.
    level : float
        The comparison's level in the procedure's units (kg for weights and rendered m2).
    interval : {1, 2} or None
        Two-interval tasks: which lift renders the comparison (the other renders the
        standard). None for yes/no tasks.
    level_index : int or None
        Index of ``level`` in the procedure's list of levels, when it has one.
    series : int or None
        Method of limits: the 0-based series this trial belongs to.
    """

    index: int
    track: str
    level: float
    interval: int | None = None
    level_index: int | None = None
    series: int | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form.

        Returns
        -------
        dict
        """
        return {
            "index": self.index,
            "track": self.track,
            "level": self.level,
            "interval": self.interval,
            "level_index": self.level_index,
            "series": self.series,
        }


@dataclass(frozen=True)
class Record:
    """One answered trial: the trial, the answer as given, and what it means.

    ``heavier`` is True when the comparison was judged heavier than the standard (for
    yes/no answers about the box: "lighter"); None for a "same" answer.
    """

    trial: Trial
    answer: str
    heavier: bool | None


def comparison_heavier(trial: Trial, answer: Any, presentation: str, allowed: Sequence[str]) -> bool | None:
    """Whether ``answer`` says the comparison felt heavier than the standard.

    Parameters
    ----------
    trial : Trial
        The trial the answer is for.
    answer : str
        Yes/no: the box against the reference ("heavier", "lighter", and "same" where
        ``allowed``). Two-interval: "first" or "second", the lift that felt heavier.
    presentation : {"yes_no", "two_interval"}
    allowed : sequence of str
        The yes/no answers the procedure accepts.

    Returns
    -------
    bool or None
        None for "same".

    Raises
    ------
    ProcedureError
        An answer the trial does not accept.
    """
    if presentation == "two_interval":
        if answer not in TWO_INTERVAL_ANSWERS:
            raise ProcedureError(f"answer must be 'first' or 'second' (which lift felt heavier); got {answer!r}")
        return (TWO_INTERVAL_ANSWERS.index(answer) + 1) == trial.interval
    if answer not in allowed:
        raise ProcedureError(f"answer must be one of {', '.join(repr(a) for a in allowed)}; got {answer!r}")
    if answer == "same":
        return None
    return answer == "lighter"  # the box lighter than the reference: the comparison heavier


def rng_for(seed: int, *purpose: int) -> np.random.Generator:
    """An independent generator for one purpose of one procedure run.

    ``numpy.random.Generator(PCG64(SeedSequence([seed, *purpose])))``: the same seed
    and purpose give the same draws on every platform and in every process.

    Parameters
    ----------
    seed : int
        The run's seed, ``0 <= seed < 2**63``.
    *purpose : int
        Small integers naming the use (e.g. the track's index and 1 for intervals).

    Returns
    -------
    numpy.random.Generator
    """
    if not (isinstance(seed, (int, np.integer)) and 0 <= seed < 2**63):
        raise ProcedureError(f"seed must be an integer in [0, 2**63); got {seed!r}")
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), *purpose])))


@dataclass
class IntervalSchedule:
    """Which interval holds the comparison, balanced in blocks of two and shuffled.

    Every two trials of a track put the comparison once first and once second, in an
    order drawn from the track's own generator, so the order is balanced within one
    trial of even and random beyond it.
    """

    rng: np.random.Generator
    _queue: list[int] = field(default_factory=list)

    def next(self) -> int:
        """The interval (1 or 2) of the next trial.

        Returns
        -------
        int
        """
        if not self._queue:
            self._queue = [int(v) for v in self.rng.permutation([1, 2])]
        return self._queue.pop(0)


@dataclass(frozen=True)
class State:
    """The state of a procedure after the answers so far (common part).

    A state is a pure function of ``(params, seed, answers)``: build it with the
    family's ``replay`` (or :func:`app.procedures.replay`), never by hand.

    Attributes
    ----------
    params : object
        The procedure's parameters.
    seed : int
    answers : tuple of str
        The answers replayed, in order.
    records : tuple of Record
        The answered trials.
    upcoming : Trial or None
        The next trial, None when finished.
    """

    params: Any
    seed: int
    answers: tuple[str, ...]
    records: tuple[Record, ...]
    upcoming: Trial | None

    @property
    def finished(self) -> bool:
        """No trial is left."""
        return self.upcoming is None

    def next_trial(self) -> Trial | None:
        """The next trial to present (None when finished).

        Returns
        -------
        Trial or None
        """
        return self.upcoming

    @property
    def n_trials(self) -> int:
        """Trials answered."""
        return len(self.records)

    def levels_and_answers(self, track: str | None = None) -> tuple[list[float], list[bool]]:
        """The level and "comparison heavier" of each answered trial (for a pooled fit).

        Parameters
        ----------
        track : str, optional
            Only this track's trials; all by default. "same" answers are left out.

        Returns
        -------
        (levels, heavier) : tuple of list
        """
        rows = [r for r in self.records if r.heavier is not None and (track is None or r.trial.track == track)]
        return [r.trial.level for r in rows], [bool(r.heavier) for r in rows]
