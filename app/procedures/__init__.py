"""Adaptive psychophysical procedures, pure: each state is a function of (parameters, seed, answers).

Families (one module each, the interface in ``base``):

``staircase``
    Transformed up-down (n-down/m-up) and weighted up-down (Kaernbach) tracks, with
    step sizes that change at given reversal counts, linear or log steps, over a
    continuous range or a list of levels; several tracks randomly interleaved.
``quest``
    QUEST+ over a (PSE, JND, lapse) grid; the next level by minimum expected entropy.
``limits``
    The method of limits: ascending and descending series (the chapter's single
    descending series is a special case).

How a server uses it
--------------------
Store each answer as it comes; to know what to present next, replay::

    from app.procedures import StaircaseParams, InterleavedParams, replay

    params = InterleavedParams(
        tracks=(
            ("p25", StaircaseParams(start=0.002, step_up=0.0005, step_down=0.0015, min_level=0.0005)),
            ("p75", StaircaseParams(start=0.012, step_up=0.0015, step_down=0.0005, min_level=0.0005)),
        ),
        presentation="two_interval",
    )
    state = replay(params, seed, stored_answers)
    trial = state.next_trial()      # None when finished
    trial.level, trial.track        # the comparison's m2 in kg, and its track
    trial.interval                  # 1 or 2: the lift that renders the comparison

Answers are strings: for yes/no comparisons the box (the standard) against the
reference, ``"heavier"`` or ``"lighter"`` (the method of limits may allow ``"same"``);
for two-interval comparisons the lift that felt heavier, ``"first"`` or ``"second"``.
The same ``(params, seed, answers)`` always give the same trials, in every process
(numpy PCG64 from ``SeedSequence([seed, purpose...])``), so a restarted server resumes
where it was, a repeated answer can be recognised by its position, and undo is
``replay(params, seed, answers[:-1])`` (:func:`undo`). Nothing here imports the web,
the database or another domain package.
"""

from .base import (
    LIMITS_ANSWERS,
    TWO_INTERVAL_ANSWERS,
    YES_NO_ANSWERS,
    ProcedureError,
    Record,
    State,
    Trial,
    comparison_heavier,
)
from .limits import LimitsParams, LimitsState, SeriesResult, replay_limits
from .procedures import METHODS, replay, undo
from .quest import QuestParams, QuestState, replay_quest
from .staircase import (
    InterleavedParams,
    StaircaseParams,
    StaircaseState,
    TrackSummary,
    replay_interleaved,
    replay_staircase,
    run_staircase,
    target_probability,
)

__all__ = [
    "LIMITS_ANSWERS",
    "TWO_INTERVAL_ANSWERS",
    "YES_NO_ANSWERS",
    "ProcedureError",
    "Record",
    "State",
    "Trial",
    "comparison_heavier",
    "LimitsParams",
    "LimitsState",
    "SeriesResult",
    "replay_limits",
    "METHODS",
    "replay",
    "undo",
    "QuestParams",
    "QuestState",
    "replay_quest",
    "InterleavedParams",
    "StaircaseParams",
    "StaircaseState",
    "TrackSummary",
    "replay_interleaved",
    "replay_staircase",
    "run_staircase",
    "target_probability",
]
