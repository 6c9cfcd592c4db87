"""Up-down staircases: transformed (n-down/m-up) and weighted (Kaernbach), single or interleaved."""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy import optimize

from .base import (
    YES_NO_ANSWERS,
    IntervalSchedule,
    Presentation,
    ProcedureError,
    Record,
    State,
    Trial,
    comparison_heavier,
    rng_for,
)

__all__ = [
    "StaircaseParams",
    "InterleavedParams",
    "StaircaseState",
    "TrackSummary",
    "target_probability",
    "replay_staircase",
    "replay_interleaved",
    "run_staircase",
]


def target_probability(n_up: int, n_down: int, step_up: float, step_down: float) -> float:
    """P("comparison heavier") at which an up-down staircase is in equilibrium.

    The level falls by ``step_down`` after ``n_down`` "heavier" answers in a row and
    rises by ``step_up`` after ``n_up`` "not heavier" in a row. At equilibrium the
    expected step is zero: ``P(down) step_down = P(up) step_up``. With ``n_up = 1``,
    ``P(down) = p**n_down`` and ``P(up) = 1 - P(down)`` (Levitt 1971: 1-up/2-down
    70.7 %, 1-up/3-down 79.4 %); with ``n_down = 1`` symmetrically; with both above 1,
    Levitt's approximation ``p**n_down step_down = (1 - p)**n_up step_up``. Weighted
    steps with 1-up/1-down give Kaernbach's ``p = step_up / (step_up + step_down)``
    (3:1 gives 75 %).

    Parameters
    ----------
    n_up, n_down : int
    step_up, step_down : float

    Returns
    -------
    float

    Examples
    --------
    >>> round(target_probability(1, 2, 1.0, 1.0), 3), round(target_probability(1, 3, 1.0, 1.0), 3)
    (0.707, 0.794)
    >>> target_probability(1, 1, 3.0, 1.0)
    0.75
    """

    def balance(p: float) -> float:
        if n_up == 1:
            down = p**n_down
            up = 1.0 - down
        elif n_down == 1:
            up = (1.0 - p) ** n_up
            down = 1.0 - up
        else:
            down, up = p**n_down, (1.0 - p) ** n_up
        return down * step_down - up * step_up

    return round(float(optimize.brentq(balance, 1e-12, 1 - 1e-12, xtol=1e-15)), 12)


@dataclass(frozen=True)
class StaircaseParams:
    """One up-down track.

    Parameters
    ----------
    start : float
        First comparison level (on a list of levels: the nearest listed level).
    step_up, step_down : float
        The level rises by ``step_up`` after ``n_up`` answers "comparison not heavier" in
        a row and falls by ``step_down`` after ``n_down`` "comparison heavier" in a row.
        In the stimulus's units on the linear scale, in natural-log units on the log
        scale (0.1 is about 10 %), in list positions (whole numbers) on a list.
    n_up, n_down : int, default 1
    step_changes : tuple of (int, float), default ()
        ``(reversals, factor)``: from that many reversals on, both steps are the base
        steps times ``factor`` (the last pair reached applies), e.g. ``((4, 0.5),)``.
    scale : {"linear", "log"}, default "linear"
    min_level, max_level : float, optional
        Bounds of a continuous range (levels are clipped to them).
    levels : tuple of float, optional
        A fixed list of levels (e.g. physical reference weights in kg), sorted here;
        the track moves along the list and stops at its ends.
    max_trials : int, default 50
    max_reversals : int, optional
        Stop after this many reversals or ``max_trials`` trials, whichever comes first.
    threshold_reversals : int, default 6
        The threshold is the mean of the last this-many reversal levels (the geometric
        mean on the log scale); None until there are that many.
    """

    start: float
    step_up: float
    step_down: float
    n_up: int = 1
    n_down: int = 1
    step_changes: tuple[tuple[int, float], ...] = ()
    scale: Literal["linear", "log"] = "linear"
    min_level: float | None = None
    max_level: float | None = None
    levels: tuple[float, ...] | None = None
    max_trials: int = 50
    max_reversals: int | None = None
    threshold_reversals: int = 6

    def __post_init__(self) -> None:
        problems = []
        for name in ("start", "step_up", "step_down"):
            if not math.isfinite(getattr(self, name)):
                problems.append(f"{name} must be a finite number")
        if self.step_up <= 0 or self.step_down <= 0:
            problems.append("step_up and step_down must be > 0")
        if self.n_up < 1 or self.n_down < 1:
            problems.append("n_up and n_down must be >= 1")
        if self.scale not in ("linear", "log"):
            problems.append("scale must be 'linear' or 'log'")
        if self.scale == "log" and (self.start <= 0 or (self.min_level is not None and self.min_level <= 0)):
            problems.append("a log-scale track needs positive levels")
        if self.levels is not None:
            if len(self.levels) < 2 or len(set(self.levels)) != len(self.levels):
                problems.append("levels must hold at least 2 distinct values")
            if self.step_up != int(self.step_up) or self.step_down != int(self.step_down):
                problems.append("on a list of levels, step_up and step_down count list positions (whole numbers)")
        if self.min_level is not None and self.max_level is not None and self.min_level >= self.max_level:
            problems.append("min_level must be < max_level")
        if self.max_trials < 1:
            problems.append("max_trials must be >= 1")
        if self.max_reversals is not None and self.max_reversals < 1:
            problems.append("max_reversals must be >= 1")
        if self.threshold_reversals < 1:
            problems.append("threshold_reversals must be >= 1")
        for reversals, factor in self.step_changes:
            if reversals < 1 or not factor > 0:
                problems.append("step_changes pairs are (reversals >= 1, factor > 0)")
        if problems:
            raise ProcedureError("; ".join(problems))

    @functools.cached_property
    def target(self) -> float:
        """P("comparison heavier") the track converges to (see :func:`target_probability`)."""
        return target_probability(self.n_up, self.n_down, self.step_up, self.step_down)


@dataclass(frozen=True)
class InterleavedParams:
    """Several tracks in one run, randomly interleaved.

    Parameters
    ----------
    tracks : tuple of (str, StaircaseParams)
        Named tracks, e.g. ``(("p25", ...), ("p75", ...))``.
    presentation : {"yes_no", "two_interval"}, default "yes_no"

    Notes
    -----
    Trials come in blocks: each block is a random permutation of the tracks not yet
    finished, drawn from the seed. The run ends when every track has.
    """

    tracks: tuple[tuple[str, StaircaseParams], ...]
    presentation: Presentation = "yes_no"

    def __post_init__(self) -> None:
        names = [name for name, _ in self.tracks]
        if not names or len(set(names)) != len(names):
            raise ProcedureError("tracks need at least one track and unique names")
        if self.presentation not in ("yes_no", "two_interval"):
            raise ProcedureError("presentation must be 'yes_no' or 'two_interval'")


@dataclass(frozen=True)
class TrackSummary:
    """One track after the answers so far.

    Attributes
    ----------
    name : str
    target : float
        The P("comparison heavier") it converges to.
    level : float
        Its next level (its last, when finished).
    n_trials : int
    reversals : tuple of float
        The levels at which the direction changed, in order.
    threshold : float or None
        Mean of the last ``threshold_reversals`` reversals (geometric on the log scale).
    finished : bool
    """

    name: str
    target: float
    level: float
    n_trials: int
    reversals: tuple[float, ...]
    threshold: float | None
    finished: bool


@dataclass
class _Track:
    """A track's mutable walk, used only while replaying."""

    name: str
    p: StaircaseParams
    position: float = 0.0  # the level, or its index on a list
    run_heavier: int = 0
    run_lighter: int = 0
    direction: int = 0
    reversals: list[float] = field(default_factory=list)
    n_trials: int = 0

    def __post_init__(self) -> None:
        if self.p.levels is not None:
            levels = sorted(self.p.levels)
            self.position = float(int(np.argmin([abs(v - self.p.start) for v in levels])))
        else:
            self.position = self._clip(self.p.start)

    def copy(self) -> _Track:
        """An independent copy (no re-initialisation)."""
        out = copy.copy(self)
        out.reversals = list(self.reversals)
        return out

    @property
    def grid(self) -> list[float] | None:
        return sorted(self.p.levels) if self.p.levels is not None else None

    @property
    def level(self) -> float:
        grid = self.grid
        return grid[int(self.position)] if grid is not None else self.position

    @property
    def finished(self) -> bool:
        p = self.p
        return self.n_trials >= p.max_trials or (p.max_reversals is not None and len(self.reversals) >= p.max_reversals)

    def _clip(self, value: float) -> float:
        lo, hi = self.p.min_level, self.p.max_level
        if lo is not None:
            value = max(value, lo)
        if hi is not None:
            value = min(value, hi)
        return value

    def _factor(self) -> float:
        factor = 1.0
        for reversals, f in sorted(self.p.step_changes):
            if len(self.reversals) >= reversals:
                factor = f
        return factor

    def update(self, heavier: bool) -> None:
        self.n_trials += 1
        if heavier:
            self.run_heavier, self.run_lighter = self.run_heavier + 1, 0
            if self.run_heavier >= self.p.n_down:
                self.run_heavier = 0
                self._move(-1)
        else:
            self.run_lighter, self.run_heavier = self.run_lighter + 1, 0
            if self.run_lighter >= self.p.n_up:
                self.run_lighter = 0
                self._move(+1)

    def _move(self, direction: int) -> None:
        if self.direction and direction != self.direction:
            self.reversals.append(self.level)
        self.direction = direction
        step = (self.p.step_up if direction > 0 else self.p.step_down) * self._factor()
        grid = self.grid
        if grid is not None:
            step = max(1, round(step))
            self.position = float(min(max(int(self.position) + direction * step, 0), len(grid) - 1))
        elif self.p.scale == "log":
            self.position = self._clip(self.position * math.exp(direction * step))
        else:
            self.position = self._clip(self.position + direction * step)

    def summary(self) -> TrackSummary:
        k = self.p.threshold_reversals
        threshold = None
        if len(self.reversals) >= k:
            last = self.reversals[-k:]
            if self.p.scale == "log":
                threshold = math.exp(math.fsum(math.log(v) for v in last) / k)
            else:
                threshold = math.fsum(last) / k
        return TrackSummary(
            name=self.name,
            target=self.p.target,
            level=self.level,
            n_trials=self.n_trials,
            reversals=tuple(self.reversals),
            threshold=threshold,
            finished=self.finished,
        )


@dataclass(frozen=True)
class StaircaseState(State):
    """A staircase run (one or several interleaved tracks) after the answers so far.

    Attributes
    ----------
    tracks : dict of str to TrackSummary
        Each track's level, reversals and threshold.
    """

    @functools.cached_property
    def tracks(self) -> dict[str, TrackSummary]:
        """Each track's level, reversals and threshold, by name."""
        return {t.name: t.summary() for t in self._walk.tracks}

    @property
    def reversals(self) -> dict[str, tuple[float, ...]]:
        """Reversal levels per track."""
        return {name: t.reversals for name, t in self.tracks.items()}

    @property
    def threshold(self) -> dict[str, float | None]:
        """Threshold per track (mean of its last reversals)."""
        return {name: t.threshold for name, t in self.tracks.items()}

    def pse_jnd(self, low: str, high: str) -> tuple[float | None, float | None]:
        """PSE and JND from two tracks aimed below and above 50 % (e.g. 25 % and 75 %).

        ``PSE = (x_low + x_high) / 2`` and ``JND = (x_high - x_low) / 2``: with tracks at
        25 % and 75 %, the 50 % point and the 75 % JND of a symmetric function.

        Parameters
        ----------
        low, high : str
            The track names.

        Returns
        -------
        (pse, jnd) : tuple of float or None
        """
        a, b = self.tracks[low].threshold, self.tracks[high].threshold
        if a is None or b is None:
            return None, None
        return (a + b) / 2.0, (b - a) / 2.0

    def answer(self, response: str) -> StaircaseState:
        """The state after one more answer (pure: this state is unchanged).

        Parameters
        ----------
        response : str

        Returns
        -------
        StaircaseState
        """
        return _advance(self, response)


def replay_staircase(params: StaircaseParams, seed: int, answers: Sequence[str]) -> StaircaseState:
    """A single track's state after ``answers`` (yes/no: the box against the reference).

    Parameters
    ----------
    params : StaircaseParams
    seed : int
    answers : sequence of str

    Returns
    -------
    StaircaseState
        One track named ``"main"``.
    """
    if not isinstance(params, StaircaseParams):
        raise ProcedureError(f"replay_staircase takes StaircaseParams; got {type(params).__name__}")
    return _replay(params, seed, answers)


def replay_interleaved(params: InterleavedParams, seed: int, answers: Sequence[str]) -> StaircaseState:
    """Interleaved tracks' state after ``answers``.

    Parameters
    ----------
    params : InterleavedParams
    seed : int
    answers : sequence of str
        Yes/no: "heavier"/"lighter" (the box against the reference); two-interval:
        "first"/"second" (the lift that felt heavier).

    Returns
    -------
    StaircaseState

    Raises
    ------
    ProcedureError
        An answer after the run finished, or one the trial does not accept.
    """
    return _replay(params, seed, answers)


def _copy_rng(rng: np.random.Generator) -> np.random.Generator:
    out = np.random.Generator(np.random.PCG64())
    out.bit_generator.state = rng.bit_generator.state
    return out


@dataclass
class _Walk:
    """The mutable replay of a run: tracks, the interleaving queue, interval schedules."""

    params: InterleavedParams
    tracks: list[_Track]
    order_rng: np.random.Generator
    intervals: list[IntervalSchedule]
    queue: list[int] = field(default_factory=list)

    def copy(self) -> _Walk:
        """An independent copy (tracks, queue and generator states)."""
        return _Walk(
            self.params,
            [t.copy() for t in self.tracks],
            _copy_rng(self.order_rng),
            [IntervalSchedule(_copy_rng(s.rng), list(s._queue)) for s in self.intervals],
            list(self.queue),
        )

    def upcoming(self, index: int) -> Trial | None:
        tracks = self.tracks
        self.queue = [i for i in self.queue if not tracks[i].finished]
        if not self.queue:
            open_tracks = [i for i, t in enumerate(tracks) if not t.finished]
            if not open_tracks:
                return None
            self.queue = [open_tracks[int(j)] for j in self.order_rng.permutation(len(open_tracks))]
        i = self.queue[0]
        t = tracks[i]
        interval = self.intervals[i].next() if self.params.presentation == "two_interval" else None
        return Trial(
            index=index,
            track=t.name,
            level=t.level,
            interval=interval,
            level_index=int(t.position) if t.p.levels is not None else None,
        )


def _state(outer, seed, answers, records, upcoming, walk: _Walk) -> StaircaseState:
    state = StaircaseState(
        params=outer,
        seed=seed,
        answers=tuple(answers),
        records=tuple(records),
        upcoming=upcoming,
    )
    object.__setattr__(state, "_walk", walk)
    return state


def _advance(state: StaircaseState, response: str) -> StaircaseState:
    """One more answer, from a copy of the cached walk (the same result as a full replay)."""
    walk = state._walk.copy()
    trial = state.upcoming
    if trial is None:
        raise ProcedureError(f"answer {len(state.answers)} comes after the staircase finished")
    record = _step(walk, trial, response)
    upcoming = walk.upcoming(trial.index + 1)
    records = (*state.records, record)
    return _state(state.params, state.seed, (*state.answers, response), records, upcoming, walk)


def _new_walk(outer: StaircaseParams | InterleavedParams, seed: int) -> _Walk:
    params = InterleavedParams((("main", outer),)) if isinstance(outer, StaircaseParams) else outer
    return _Walk(
        params=params,
        tracks=[_Track(name, p) for name, p in params.tracks],
        order_rng=rng_for(seed, 0),
        intervals=[IntervalSchedule(rng_for(seed, 1, i)) for i in range(len(params.tracks))],
    )


def run_staircase(
    params: StaircaseParams | InterleavedParams, seed: int, respond: Callable[[Trial], str]
) -> StaircaseState:
    """A whole run at once, each answer from ``respond`` (a simulated observer).

    The same state as `replay_staircase` / `replay_interleaved` of the answers given,
    built by updating one walk in place rather than copying it for every answer (the
    power analysis runs thousands of runs).

    Parameters
    ----------
    params : StaircaseParams or InterleavedParams
    seed : int
        The run's seed.
    respond : callable
        Takes the `Trial` to present and returns its answer.

    Returns
    -------
    StaircaseState
        Finished.

    Raises
    ------
    ProcedureError
        An answer the trial does not accept.
    """
    walk = _new_walk(params, seed)
    answers: list[str] = []
    records: list[Record] = []
    trial = walk.upcoming(0)
    while trial is not None:
        response = respond(trial)
        records.append(_step(walk, trial, response))
        answers.append(response)
        trial = walk.upcoming(trial.index + 1)
    return _state(params, seed, answers, records, None, walk)


def _step(walk: _Walk, trial: Trial, response: str) -> Record:
    """Apply one answer to the walk in place."""
    heavier = comparison_heavier(trial, response, walk.params.presentation, YES_NO_ANSWERS)
    walk.queue.pop(0)
    next(t for t in walk.tracks if t.name == trial.track).update(bool(heavier))
    return Record(trial, response, heavier)


def _replay(outer: StaircaseParams | InterleavedParams, seed: int, answers: Sequence[str]) -> StaircaseState:
    # One walk updated in place (a copy per answer made the server's replay of a
    # 50-trial run quadratic in copies); `StaircaseState.answer` still copies.
    walk = _new_walk(outer, seed)
    records: list[Record] = []
    trial = walk.upcoming(0)
    for i, response in enumerate(answers):
        if trial is None:
            raise ProcedureError(f"answer {i} comes after the staircase finished")
        records.append(_step(walk, trial, response))
        trial = walk.upcoming(trial.index + 1)
    return _state(outer, seed, answers, records, trial, walk)
