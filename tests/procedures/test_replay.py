"""Every procedure's state is a pure function of (parameters, seed, answers): replay, undo, seeds."""

from __future__ import annotations

import numpy as np
import pytest

from app.procedures import (
    InterleavedParams,
    LimitsParams,
    ProcedureError,
    QuestParams,
    StaircaseParams,
    replay,
    run_staircase,
    undo,
)
from sim_backend.observer import PsychometricObserver

STAIR = StaircaseParams(start=0.009, step_up=0.0006, step_down=0.0006, n_down=2, min_level=0.0005, max_trials=30)
INTERLEAVED = InterleavedParams(
    tracks=(
        ("p25", StaircaseParams(start=0.002, step_up=0.0002, step_down=0.0006, min_level=0.0002, max_trials=20)),
        ("p75", StaircaseParams(start=0.009, step_up=0.0006, step_down=0.0002, min_level=0.0002, max_trials=20)),
    ),
    presentation="two_interval",
)
QUEST = QuestParams(
    stimuli=tuple(np.linspace(0.001, 0.012, 23)),
    pse=tuple(np.linspace(0.001, 0.012, 23)),
    jnd=tuple(np.geomspace(0.0002, 0.004, 8)),
    max_trials=25,
    presentation="two_interval",
)
LIMITS = LimitsParams(levels=tuple(round(0.001 * i, 3) for i in range(1, 13)), series=4)
ALL = {"staircase": STAIR, "interleaved": INTERLEAVED, "quest": QUEST, "limits": LIMITS}


def run(params, seed, observer_seed=0):
    observer = PsychometricObserver(pse=0.005, seed=observer_seed)
    state = replay(params, seed, [])
    while not state.finished:
        state = state.answer(observer.answer(state.next_trial()))
    return state


@pytest.mark.parametrize("name", sorted(ALL))
def test_replaying_the_answers_gives_the_same_trials(name):
    params = ALL[name]
    live = run(params, seed=42)
    again = replay(params, 42, live.answers)
    assert [r.trial for r in again.records] == [r.trial for r in live.records]
    assert again.finished and again.next_trial() is None
    # Each prefix gives the trial that was presented after it: a restart resumes.
    for i in (0, 3, len(live.answers) // 2):
        assert replay(params, 42, live.answers[:i]).next_trial() == live.records[i].trial


@pytest.mark.parametrize("name", sorted(ALL))
def test_undo_rewinds_to_the_previous_trial(name):
    params = ALL[name]
    live = run(params, seed=5)
    back = undo(replay(params, 5, live.answers[:7]))
    assert back.answers == live.answers[:6]
    assert back.next_trial() == live.records[6].trial


def test_seeds_change_the_interleaving_and_the_intervals_only():
    a, b = run(INTERLEAVED, seed=1), run(INTERLEAVED, seed=2)
    order = lambda s: [r.trial.track for r in s.records]  # noqa: E731
    assert order(a) != order(b)
    assert [r.trial.interval for r in a.records] != [r.trial.interval for r in b.records]
    assert run(STAIR, 1, 3).answers == run(STAIR, 2, 3).answers  # one track, yes/no: nothing to draw


def test_intervals_are_balanced_within_each_track():
    state = run(INTERLEAVED, seed=9)
    for track in ("p25", "p75"):
        intervals = [r.trial.interval for r in state.records if r.trial.track == track]
        pairs = [sorted(intervals[i : i + 2]) for i in range(0, len(intervals) - 1, 2)]
        assert all(p == [1, 2] for p in pairs)


def test_interleaved_blocks_take_each_open_track_once():
    state = run(INTERLEAVED, seed=4)
    tracks = [r.trial.track for r in state.records]
    for i in range(0, 40, 2):
        assert sorted(tracks[i : i + 2]) == ["p25", "p75"]


def test_two_interval_answers_name_the_lift():
    state = replay(INTERLEAVED, 3, [])
    trial = state.next_trial()
    first = state.answer("first").records[-1]
    assert first.heavier == (trial.interval == 1)
    with pytest.raises(ProcedureError, match="'first' or 'second'"):
        state.answer("heavier")


def test_answers_after_the_end_and_bad_answers_are_refused():
    done = run(STAIR, 1)
    with pytest.raises(ProcedureError, match="finished"):
        replay(STAIR, 1, (*done.answers, "heavier"))
    with pytest.raises(ProcedureError, match="one of"):
        replay(STAIR, 1, ["maybe"])
    with pytest.raises(ProcedureError, match="seed"):
        replay(STAIR, -1, [])
    with pytest.raises(ProcedureError, match="no procedure"):
        replay(object(), 1, [])


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(step_up=0.0), "step_up and step_down must be > 0"),
        (dict(n_down=0), "n_up and n_down"),
        (dict(levels=(0.01, 0.02), step_up=0.5), "whole numbers"),
        (dict(min_level=0.02, max_level=0.01), "min_level"),
        (dict(scale="log", start=-1.0), "positive"),
    ],
)
def test_staircase_parameters_are_checked(kwargs, match):
    base = dict(start=0.01, step_up=0.001, step_down=0.001)
    with pytest.raises(ProcedureError, match=match):
        StaircaseParams(**{**base, **kwargs})


@pytest.mark.parametrize("name", ["staircase", "interleaved"])
def test_a_whole_run_at_once_is_the_replay_of_its_answers(name):
    params = ALL[name]
    observer = PsychometricObserver(pse=0.005, seed=3)
    whole = run_staircase(params, 11, observer.answer)
    again = replay(params, 11, whole.answers)
    assert whole.finished and whole.records == again.records
    assert whole.threshold == again.threshold and whole.reversals == again.reversals
    assert whole.answers == run(params, 11, observer_seed=3).answers  # the same observer, answer by answer
