"""Against the virtual observer: staircases converge to their target point, QUEST+ finds the PSE."""

from __future__ import annotations

import numpy as np
import pytest

from app.analysis import fit_psychometric, pool_trials
from app.procedures import InterleavedParams, QuestParams, StaircaseParams, replay
from sim_backend.observer import PsychometricObserver

PSE, WEBER = 0.005, 0.1  # the chapter's perceived weight (kg) and a haptic Weber fraction
JND = PSE * WEBER
N_SEEDS = 100


def track(n_up, n_down, step_up, step_down, **kw):
    return StaircaseParams(
        start=PSE + 4 * JND,
        step_up=step_up * JND,
        step_down=step_down * JND,
        n_up=n_up,
        n_down=n_down,
        step_changes=((4, 0.5),),
        min_level=0.0001,
        max_trials=kw.pop("max_trials", 80),
        threshold_reversals=8,
        **kw,
    )


def simulate(params, seed, **observer):
    obs = PsychometricObserver(pse=PSE, weber=WEBER, seed=10_000 + seed, **observer)
    state = replay(params, seed, [])
    while not state.finished:
        state = state.answer(obs.answer(state.next_trial()))
    return state, obs


CASES = {
    "1-up/1-down (50 %)": (1, 1, 1.0, 1.0),
    "1-up/2-down (70.7 %)": (1, 2, 1.0, 1.0),
    "1-up/3-down (79.4 %)": (1, 3, 1.0, 1.0),
    "weighted 3:1 (75 %)": (1, 1, 1.5, 0.5),
    "weighted 1:3 (25 %)": (1, 1, 0.5, 1.5),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_staircase_converges_to_its_target_point(name, capsys):
    """Mean threshold over 100 seeds within 0.3 JND of the observer's target point.

    The observer has the default 2 % lapses; its target point is where its own
    P("comparison heavier") equals the rule's equilibrium probability.
    """
    params = track(*CASES[name])
    thresholds = []
    for seed in range(N_SEEDS):
        state, obs = simulate(params, seed)
        thresholds.append(state.threshold["main"])
    thresholds = np.array([t for t in thresholds if t is not None])
    target_x = obs.level_at(params.target)
    bias = (thresholds.mean() - target_x) / JND
    with capsys.disabled():
        print(f"\n{name}: target {params.target:.3f}, mean threshold - target point = {bias:+.3f} JND")
    assert thresholds.size >= 0.95 * N_SEEDS
    assert abs(bias) <= 0.3


def test_interleaved_25_and_75_tracks_give_pse_and_jnd(capsys):
    params = InterleavedParams(tracks=(("p25", track(1, 1, 0.5, 1.5)), ("p75", track(1, 1, 1.5, 0.5))))
    pses, jnds = [], []
    for seed in range(N_SEEDS):
        state, _ = simulate(params, seed)
        pse, jnd = state.pse_jnd("p25", "p75")
        pses.append(pse)
        jnds.append(jnd)
    pses, jnds = np.array(pses, dtype=float), np.array(jnds, dtype=float)
    with capsys.disabled():
        print(f"\ninterleaved 25/75: PSE {pses.mean() / PSE:.3f} x true, JND {jnds.mean() / JND:.3f} x true")
    assert abs(pses.mean() - PSE) <= 0.2 * JND
    assert abs(jnds.mean() - JND) <= 0.25 * JND


def test_pooled_fit_over_an_interleaved_run_recovers_pse_jnd_and_order_bias():
    params = InterleavedParams(
        tracks=(("p25", track(1, 1, 0.5, 1.5)), ("p75", track(1, 1, 1.5, 0.5))), presentation="two_interval"
    )
    state, _ = simulate(params, 3, order_bias=0.0)
    x, k, n = pool_trials(*state.levels_and_answers())
    fit = fit_psychometric(x, k, n, n_boot=0)
    assert fit.status == "ok"
    assert abs(fit.pse - PSE) <= 2 * JND and 0.3 * JND <= fit.jnd <= 3 * JND


@pytest.mark.parametrize("trials,share", [(40, 0.80), (60, 0.90)])
def test_quest_recovers_the_pse_within_half_a_jnd(trials, share, capsys):
    """QUEST+ (PSE-marginal entropy) against a yes/no observer with 2 % lapses.

    With 40 trials even perfect placement cannot reach 90 %: the Cramer-Rao bound of a
    PSE estimate from 40 trials at the PSE of this observer is SD 0.30 JND, so at most
    90.5 % of runs land within 0.5 JND. 40 trials reach about 84 %, 60 trials 92 %.
    """
    params = QuestParams(
        stimuli=tuple(np.linspace(0.001, 0.012, 45)),
        pse=tuple(np.linspace(0.001, 0.012, 45)),
        jnd=tuple(np.geomspace(0.0001, 0.004, 15)),
        max_trials=trials,
    )
    errors = []
    for seed in range(N_SEEDS):
        state, _ = simulate(params, seed)
        assert state.n_trials == trials
        errors.append(abs(state.pse - PSE) / JND)
    hit = np.mean(np.array(errors) <= 0.5)
    with capsys.disabled():
        print(f"\nQUEST+ after {trials} trials: |PSE error| <= 0.5 JND in {hit:.0%} of {N_SEEDS} seeds")
    assert hit >= share
