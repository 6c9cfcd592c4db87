"""QUEST+ (Watson 2017) over (PSE, JND, lapse): a numpy grid posterior, the next level by minimum expected entropy."""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy import special

from .base import YES_NO_ANSWERS, IntervalSchedule, Presentation, ProcedureError, Record, State, Trial, rng_for
from .base import comparison_heavier as _heavier

__all__ = ["QuestParams", "QuestState", "replay_quest", "psychometric"]

_LN3 = float(np.log(3.0))


def psychometric(x: np.ndarray, pse: np.ndarray, jnd: np.ndarray, lapse: np.ndarray) -> np.ndarray:
    """P("comparison heavier") = lapse + (1 - 2 lapse) logistic(ln 3 (x - pse) / jnd).

    The logistic in PSE/JND form (``F(pse) = 1/2``, ``F(pse + jnd) = 3/4``) with equal
    lower and upper asymptotes, the model of a "which was heavier" or yes/no
    comparison. Arrays broadcast.

    Parameters
    ----------
    x, pse, jnd, lapse : ndarray

    Returns
    -------
    ndarray
    """
    return lapse + (1.0 - 2.0 * lapse) * special.expit(_LN3 * (x - pse) / jnd)


@dataclass(frozen=True)
class QuestParams:
    """QUEST+ over a grid of (PSE, JND, lapse).

    Parameters
    ----------
    stimuli : tuple of float
        The levels it may present (e.g. 41 comparison masses, or the reference weights).
    pse : tuple of float
        Grid of PSE values (uniform prior).
    jnd : tuple of float
        Grid of JND values, positive (uniform prior over the listed values: list them
        log-spaced for a log-uniform prior).
    lapse : tuple of float, default (0.0, 0.02, 0.05)
        Grid of lapse rates, each in [0, 0.5) (uniform prior).
    max_trials : int, default 40
    min_trials : int, default 10
    target_sd : float, optional
        Stop once the posterior SD of the PSE is at most this (after ``min_trials``).
    presentation : {"yes_no", "two_interval"}, default "yes_no"
    entropy_of : {"pse", "all"}, default "pse"
        Whose expected entropy the next level minimises: the PSE's marginal posterior
        (the PSE is what the run measures; JND and lapse are nuisance parameters), or
        the joint posterior over the whole grid (Watson's default, which spends trials
        on the slope: the PSE error after 40 trials is then about a third larger).

    Notes
    -----
    Own grid implementation (numpy), not the ``questplus`` package: replaying a run of
    40 answers costs about a millisecond here, where ``questplus`` spends tens of
    milliseconds per update and keeps its state in a mutable object; the test suite
    checks that both choose the same levels on the same grid.
    """

    stimuli: tuple[float, ...]
    pse: tuple[float, ...]
    jnd: tuple[float, ...]
    lapse: tuple[float, ...] = (0.0, 0.02, 0.05)
    max_trials: int = 40
    min_trials: int = 10
    target_sd: float | None = None
    presentation: Presentation = "yes_no"
    entropy_of: Literal["pse", "all"] = "pse"

    def __post_init__(self) -> None:
        problems = []
        if len(self.stimuli) < 2 or len(set(self.stimuli)) != len(self.stimuli):
            problems.append("stimuli must hold at least 2 distinct levels")
        if len(self.pse) < 2:
            problems.append("pse must hold at least 2 grid values")
        if not self.jnd or min(self.jnd) <= 0:
            problems.append("jnd must hold positive grid values")
        if not self.lapse or min(self.lapse) < 0 or max(self.lapse) >= 0.5:
            problems.append("lapse values must lie in [0, 0.5)")
        if self.max_trials < 1 or not 0 <= self.min_trials <= self.max_trials:
            problems.append("need 0 <= min_trials <= max_trials and max_trials >= 1")
        if self.target_sd is not None and not self.target_sd > 0:
            problems.append("target_sd must be > 0")
        if self.presentation not in ("yes_no", "two_interval"):
            problems.append("presentation must be 'yes_no' or 'two_interval'")
        if self.entropy_of not in ("pse", "all"):
            problems.append("entropy_of must be 'pse' or 'all'")
        if problems:
            raise ProcedureError("; ".join(problems))

    def grid(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The parameter grid as flat arrays (pse, jnd, lapse), PSE outermost.

        Returns
        -------
        tuple of ndarray
        """
        p, j, lam = np.meshgrid(self.pse, self.jnd, self.lapse, indexing="ij")
        return p.ravel(), j.ravel(), lam.ravel()


@dataclass(frozen=True)
class QuestState(State):
    """A QUEST+ run after the answers so far.

    Attributes
    ----------
    posterior : ndarray
        Posterior over the grid, shape (len(pse), len(jnd), len(lapse)).
    """

    posterior: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)

    def _marginal_moments(self, axis_values: Sequence[float], keep: int) -> tuple[float, float]:
        axes = tuple(a for a in range(3) if a != keep)
        w = self.posterior.sum(axis=axes)
        v = np.asarray(axis_values, dtype=float)
        mean = float(w @ v)
        return mean, float(np.sqrt(max(w @ (v - mean) ** 2, 0.0)))

    @property
    def pse(self) -> float:
        """Posterior mean of the PSE."""
        return self._marginal_moments(self.params.pse, 0)[0]

    @property
    def pse_sd(self) -> float:
        """Posterior SD of the PSE."""
        return self._marginal_moments(self.params.pse, 0)[1]

    @property
    def jnd(self) -> float:
        """Posterior mean of the JND."""
        return self._marginal_moments(self.params.jnd, 1)[0]

    @property
    def lapse(self) -> float:
        """Posterior mean of the lapse rate."""
        return self._marginal_moments(self.params.lapse, 2)[0]

    @property
    def threshold(self) -> dict[str, float]:
        """``{"main": posterior mean PSE}``, for a uniform view across procedures."""
        return {"main": self.pse}

    @property
    def reversals(self) -> dict[str, tuple[float, ...]]:
        """QUEST+ has no reversals; empty per track."""
        return {"main": ()}

    def answer(self, response: str) -> QuestState:
        """The state after one more answer (pure; the same as replaying all of them).

        Parameters
        ----------
        response : str

        Returns
        -------
        QuestState
        """
        return _advance(self, response)


@dataclass(frozen=True)
class _Model:
    """The likelihood table of a parameter set, built once per replay."""

    stim: np.ndarray
    pse: np.ndarray
    like: np.ndarray  # (S, G): P(comparison heavier | stimulus, theta)
    like_log: np.ndarray  # L log L
    unlike_log: np.ndarray  # (1 - L) log(1 - L)


def _model(params: QuestParams) -> _Model:
    stim = np.asarray(params.stimuli, dtype=float)
    pse, jnd, lapse = params.grid()
    like = np.clip(psychometric(stim[:, None], pse[None, :], jnd[None, :], lapse[None, :]), 1e-12, 1 - 1e-12)
    return _Model(stim, pse, like, like * np.log(like), (1.0 - like) * np.log1p(-like))


def _choose(params: QuestParams, model: _Model, log_post: np.ndarray, index: int, schedule) -> Trial | None:
    if index >= params.max_trials:
        return None
    w = np.exp(log_post - log_post.max())
    w /= w.sum()
    if params.target_sd is not None and index >= params.min_trials:
        mean = w @ model.pse
        if np.sqrt(max(w @ (model.pse - mean) ** 2, 0.0)) <= params.target_sd:
            return None
    # Entropy of the posterior after each answer, through matrix-vector products: with
    # q = w L / p1, -sum q log q = log p1 - (L @ (w log w) + (L log L) @ w) / p1.
    wlogw = special.xlogy(w, w)
    p1 = model.like @ w
    p0 = 1.0 - p1
    h1 = np.log(p1) - (model.like @ wlogw + model.like_log @ w) / p1
    h0 = np.log(p0) - ((wlogw.sum() - model.like @ wlogw) + model.unlike_log @ w) / p0
    expected = p1 * h1 + p0 * h0
    if params.entropy_of == "pse":
        n_pse = len(params.pse)
        m1 = (model.like * w[None, :]).reshape(model.stim.size, n_pse, -1).sum(axis=2) / p1[:, None]
        m0 = (w.reshape(n_pse, -1).sum(axis=1)[None, :] - m1 * p1[:, None]) / p0[:, None]
        expected = -p1 * special.xlogy(m1, m1).sum(axis=1) - p0 * special.xlogy(m0, m0).sum(axis=1)
    s = int(np.argmin(expected))
    interval = schedule.next() if params.presentation == "two_interval" else None
    return Trial(index=index, track="main", level=float(model.stim[s]), interval=interval, level_index=s)


def _state(params, seed, answers, records, upcoming, log_post, model, schedule) -> QuestState:
    w = np.exp(log_post - log_post.max())
    state = QuestState(
        params=params,
        seed=seed,
        answers=tuple(answers),
        records=tuple(records),
        upcoming=upcoming,
        posterior=(w / w.sum()).reshape(len(params.pse), len(params.jnd), len(params.lapse)),
    )
    object.__setattr__(state, "_cache", (log_post, model, schedule))
    return state


def _advance(state: QuestState, response: str) -> QuestState:
    """One more answer, from the cached posterior (the same result as a full replay)."""
    params = state.params
    log_post, model, schedule = state._cache
    trial = state.upcoming
    if trial is None:
        raise ProcedureError(f"answer {len(state.answers)} comes after the QUEST+ run finished")
    heavier = bool(_heavier(trial, response, params.presentation, YES_NO_ANSWERS))
    row = model.like[trial.level_index]
    log_post = log_post + np.log(row if heavier else 1.0 - row)
    schedule = copy.deepcopy(schedule)
    upcoming = _choose(params, model, log_post, trial.index + 1, schedule)
    records = (*state.records, Record(trial, response, heavier))
    return _state(params, state.seed, (*state.answers, response), records, upcoming, log_post, model, schedule)


def replay_quest(params: QuestParams, seed: int, answers: Sequence[str]) -> QuestState:
    """A QUEST+ run's state after ``answers``.

    The posterior is the prior times the likelihood of every answer so far; the next
    level minimises the expected entropy of the posterior after its answer (ties go
    to the lower level).

    Parameters
    ----------
    params : QuestParams
    seed : int
        Draws the intervals of a two-interval run (the levels are deterministic).
    answers : sequence of str

    Returns
    -------
    QuestState
    """
    if not isinstance(params, QuestParams):
        raise ProcedureError(f"replay_quest takes QuestParams; got {type(params).__name__}")
    model = _model(params)
    schedule = IntervalSchedule(rng_for(seed, 1, 0))
    log_post = np.zeros(model.pse.size)
    state = _state(params, seed, (), (), _choose(params, model, log_post, 0, schedule), log_post, model, schedule)
    for response in answers:
        state = _advance(state, response)
    return state
