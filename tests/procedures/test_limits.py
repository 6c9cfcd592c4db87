"""Method of limits: the chapter's single descending series is the special case."""

from __future__ import annotations

import itertools

from app.procedures import LimitsParams, replay
from app.protocols import CHAPTER_REFERENCES_KG, series_outcome


def test_one_descending_series_with_same_is_the_chapters_series():
    refs = CHAPTER_REFERENCES_KG[:5]
    params = LimitsParams(levels=refs, series=1, allow_same=True)
    for n in range(1, len(refs) + 1):
        for answers in itertools.product(("lighter", "same", "heavier"), repeat=n):
            if any(a != "lighter" for a in answers[:-1]):
                continue  # the series would have stopped earlier
            state = replay(params, 0, answers)
            ours = state.series_results[0] if state.series_results else None
            ref = series_outcome(refs, list(answers))
            assert (ours is not None) == ref.done
            if ours is not None:
                assert (ours.estimate, ours.censored) == (ref.estimate_kg, ref.censored)


def test_alternating_series_directions_and_threshold():
    params = LimitsParams(levels=(0.01, 0.02, 0.03, 0.04), series=2)
    state = replay(params, 0, ["lighter", "lighter", "heavier", "heavier", "lighter"])
    assert [s.direction for s in state.series_results] == ["descending", "ascending"]
    assert [s.estimate for s in state.series_results] == [0.025, 0.015]
    assert state.finished and state.threshold["main"] == 0.02
