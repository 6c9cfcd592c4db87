"""The dispatcher: one ``replay`` for every procedure family."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from .base import ProcedureError, State
from .limits import LimitsParams, replay_limits
from .quest import QuestParams, replay_quest
from .staircase import InterleavedParams, StaircaseParams, replay_interleaved, replay_staircase

__all__ = ["METHODS", "replay", "undo"]

#: Parameter type -> (name, replay function).
METHODS: dict[type, tuple[str, Any]] = {
    StaircaseParams: ("staircase", replay_staircase),
    InterleavedParams: ("interleaved", replay_interleaved),
    QuestParams: ("quest", replay_quest),
    LimitsParams: ("method_of_limits", replay_limits),
}


def replay(params: Any, seed: int, answers: Sequence[str]) -> State:
    """The state of any procedure after ``answers``: the server's one entry point.

    Parameters
    ----------
    params : StaircaseParams, InterleavedParams, QuestParams or LimitsParams
    seed : int
        The run's seed (``0 <= seed < 2**63``), e.g. the trial or session seed.
    answers : sequence of str
        Every stored answer of the run, in order.

    Returns
    -------
    State
        ``next_trial()``, ``finished``, ``records``, and the family's ``threshold``
        and ``reversals`` per track.

    Raises
    ------
    ProcedureError
        Unknown parameters, a bad seed, or an answer that does not fit its trial.
    """
    try:
        _, fn = METHODS[type(params)]
    except KeyError:
        raise ProcedureError(f"no procedure takes {type(params).__name__}") from None
    return fn(params, seed, answers)


def undo(state: State) -> State:
    """The state without its last answer (the same as replaying one answer fewer).

    Parameters
    ----------
    state : State

    Returns
    -------
    State
    """
    return replay(state.params, state.seed, state.answers[:-1])
