"""Order (interval) bias of two-interval comparisons, against the virtual observer's known bias.

The observer (sim_backend/observer.py) feels the second lift heavier by ``order_bias``
JNDs, so its comparison-first PSE is ``pse + order_bias * jnd`` and its comparison-second
PSE ``pse - order_bias * jnd``: ``bias_jnd`` should recover ``order_bias``. Seeds are
fixed; tolerances are stated with each test.
"""

from __future__ import annotations

import numpy as np
import pytest

from app.analysis import comparison_heavier, order_bias
from app.procedures import replay
from app.protocols import get_preset
from sim_backend.observer import PsychometricObserver

PSE, WEBER = 0.03, 0.1
JND = PSE * WEBER


class _Trial:
    def __init__(self, level: float, interval: int) -> None:
        self.level, self.interval = level, interval


def constant_stimuli(seed: int, bias: float, per_level: int = 40):
    """7 levels at PSE ± 3 JND, each `per_level` times, the comparison first in half of them."""
    observer = PsychometricObserver(pse=PSE, weber=WEBER, lapse=0.02, order_bias=bias, seed=seed)
    rng = np.random.default_rng(seed)
    levels = np.repeat(PSE + JND * np.arange(-3, 4), per_level)
    intervals = np.tile([1, 2], levels.size // 2)
    rng.shuffle(intervals)
    answers = [observer.answer(_Trial(lv, iv)) for lv, iv in zip(levels, intervals)]
    return levels, intervals, answers


@pytest.mark.parametrize("bias", [0.5, 0.0, -0.3])
def test_recovers_the_observers_order_bias(bias):
    # 12 datasets of 280 trials: the bias in one dataset has an SD of about 0.14 JND, so
    # the mean over 12 lies within 0.1 JND of the truth (2.5 SD); the 95 % profile
    # interval covers the true shift in at least 10 of 12 (11.4 expected).
    estimates, covered = [], 0
    for seed in range(12):
        res = order_bias(*constant_stimuli(seed, bias))
        assert res.status == "ok" and res.n_comparison_first == res.n_comparison_second == 140
        estimates.append(res.bias_jnd)
        low, high = res.bias_ci
        covered += low <= bias * JND <= high
        assert res.pse_first - res.pse_second == pytest.approx(2 * res.bias_kg)
    mean = float(np.mean(estimates))
    print(f"order bias {bias:+.1f} JND: mean estimate {mean:+.3f} JND, interval covers {covered}/12")
    assert abs(mean - bias) <= 0.1
    assert covered >= 10


def test_no_bias_leaves_the_proportion_of_first_answers_at_one_half():
    res = order_bias(*constant_stimuli(3, 0.0, per_level=60))
    low, high = res.p_first_ci
    assert low <= 0.5 <= high
    biased = order_bias(*constant_stimuli(3, 0.8, per_level=60))
    assert biased.p_first < 0.5 and biased.p_first_ci[1] < 0.5  # the second lift wins more often


def test_recovers_the_bias_from_interleaved_staircases():
    # The preset's two tracks (about 54 trials a run): one run's bias has an SD of about
    # 0.35 JND; the mean over 12 runs lies within 0.25 JND of the truth. Measured in kg
    # against the observer's JND: a single run's fitted JND is too unsteady to divide by.
    params = get_preset("weight-jnd-staircase").instruments.staircase.procedure_params()
    estimates = []
    for seed in range(12):
        observer = PsychometricObserver(pse=PSE, weber=WEBER, lapse=0.02, order_bias=0.5, seed=seed)
        state = replay(params, seed, [])
        while not state.finished:
            state = state.answer(observer.answer(state.next_trial()))
        trials = [r.trial for r in state.records]
        res = order_bias([t.level for t in trials], [t.interval for t in trials], list(state.answers))
        assert res.status == "ok"
        estimates.append(res.bias_kg / JND)
    assert abs(float(np.mean(estimates)) - 0.5) <= 0.25


def test_answers_as_strings_or_as_comparison_heavier_agree():
    levels, intervals, answers = constant_stimuli(5, 0.4, per_level=20)
    a = order_bias(levels, intervals, answers)
    b = order_bias(levels, intervals, comparison_heavier(intervals, answers).tolist())
    assert a.bias_kg == pytest.approx(b.bias_kg) and a.p_first == b.p_first
    assert comparison_heavier([1, 2], ["first", "first"]).tolist() == [True, False]


def test_degenerate_data_get_a_status_not_an_estimate():
    levels = [0.02, 0.03, 0.04] * 10
    one = order_bias(levels, [1] * 30, ["first"] * 15 + ["second"] * 15)
    assert one.status == "one_interval" and one.bias_kg is None and "same lift" in one.notes[0]
    flat = order_bias(levels, [1, 2] * 15, ["first", "second", "second", "first", "first", "second"] * 5)
    assert flat.status == "flat" and flat.bias_kg is None and flat.bias_ci is None


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="equal length"):
        order_bias([0.01, 0.02], [1], ["first", "second"])
    with pytest.raises(ValueError, match="intervals must be 1 or 2"):
        order_bias([0.01, 0.02], [1, 3], ["first", "second"])
    with pytest.raises(ValueError, match="'first' or 'second'"):
        order_bias([0.01, 0.02], [1, 2], ["left", "second"])
    with pytest.raises(ValueError, match="model"):
        order_bias([0.01, 0.02], [1, 2], ["first", "second"], model="weibull")
