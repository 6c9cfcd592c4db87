"""Virtual subjects: the operator model's behaviour, the same person across boxes, the instruments."""

import math

import numpy as np
import pytest

from sim_backend import (
    PERFORMANCE_CRITERIA,
    AssistParams,
    Box,
    ConstantMass,
    ExponentialMass,
    VirtualSubject,
    simulate,
    simulate_batch,
    trial_metrics,
)
from sim_backend.subjects import trial_effort_and_difficulty

P = AssistParams(m2=0.03)


def test_subject_is_deterministic_and_same_person_across_boxes():
    a, b = VirtualSubject(5, "large"), VirtualSubject(5, "large")
    assert a.parameters == b.parameters
    small = a.with_box("small")
    assert small.parameters["stiffness"] == a.parameters["stiffness"]
    assert small.parameters["expected_inertia"] == a.parameters["expected_inertia"]
    assert small.parameters["reach_distance"] < a.parameters["reach_distance"]
    custom = VirtualSubject(5, Box("huge", 30, 10, 10), stiffness=300.0)
    assert custom.parameters["stiffness"] == 300.0
    assert custom.parameters["reach_distance"] <= 0.16
    with pytest.raises(ValueError, match="box"):
        VirtualSubject(0, "tiny")
    with pytest.raises(ValueError, match="override"):
        VirtualSubject(0, spring=1.0)


def test_no_force_before_the_onset_and_the_plan_is_in_range():
    vs = VirtualSubject(2)
    res = simulate(P, ConstantMass(0.5), vs, 5.0)
    p = vs.parameters
    before = res.t < p["onset"]
    assert np.all(res.force[before] == 0.0) and np.all(res.x[before] == 0.0)
    assert 0.10 <= p["reach_distance"] <= 0.16 and 1.7 <= p["reach_duration"] <= 2.0
    # the reach ends near the planned distance; the hand lets go before the trial ends
    assert abs(res.x[-1] - p["reach_distance"]) < 0.01
    assert res.force[-1] == 0.0


def test_a_heavy_start_slows_the_reach_and_lowers_the_peaks():
    # the novel law's 6.5 kg at onset is above the inertia the operator expects: it
    # moves more slowly (lower peak acceleration and force), as in the chapter
    vs = VirtualSubject(1, "medium")
    const = trial_metrics(simulate(P, ConstantMass(1.0), vs, 5.0))
    novel_res = simulate(P, ExponentialMass(1.0, 6.0, 6.0), vs, 5.0)
    novel = trial_metrics(novel_res)
    assert novel_res.t_on is not None
    assert novel.peak_acceleration < 0.75 * const.peak_acceleration
    assert novel.peak_load_force < const.peak_load_force
    # an inertia within the expected one does not change the pace: m1 = 0.5 and 1.0
    # move alike (Table 4: similar velocities)
    light = trial_metrics(simulate(P, ConstantMass(0.5), vs, 5.0))
    assert light.peak_velocity == pytest.approx(const.peak_velocity, rel=0.05)


def test_operator_stepped_from_python_gives_the_kernels_force():
    vs = VirtualSubject(4, "small")
    law = ExponentialMass(0.5, 6.0, 6.0)
    res = simulate(P, law, vs, 3.0)
    op = vs.operator(P.dt)
    forces = [op.force(res.t[k], res.x[k], res.v[k], res.m1[k - 1] if k else 6.5) for k in range(len(res.t))]
    np.testing.assert_array_equal(forces, res.force)
    op.reset()
    assert op.force(0.0, 0.0, 0.0, 6.5) == 0.0


def test_instruments_in_range_and_deterministic():
    law = ConstantMass(1.0)
    res = simulate(P, law, VirtualSubject(3), 5.0)
    vs = VirtualSubject(3)
    m = [vs.rate_maneuverability(res, P, law, rng=np.random.default_rng(i)) for i in range(20)]
    assert all(-2 <= s <= 2 and isinstance(s, int) for s in m)
    assert m == [vs.rate_maneuverability(res, P, law, rng=np.random.default_rng(i)) for i in range(20)]
    novel = ExponentialMass(0.5, 6.0, 6.0)
    res2 = simulate(P, novel, vs, 5.0)
    for c in PERFORMANCE_CRITERIA:
        s = vs.rate_performance(res2, P, novel, c, rng=np.random.default_rng(1))
        assert -3 <= s <= 3 and s == vs.rate_performance(res2, P, novel, c, rng=np.random.default_rng(1))
    with pytest.raises(ValueError, match="criterion"):
        vs.rate_performance(res2, P, novel, "speed", rng=np.random.default_rng(1))
    answers = {vs.judge_weight(P, r, rng=np.random.default_rng(9)) for r in (0.001, 0.0053, 0.05)}
    assert answers <= {"heavier", "same", "lighter"}
    assert vs.judge_weight(P, 0.05, rng=1) == "lighter" and vs.judge_weight(P, 0.001, rng=1) == "heavier"
    forced = {vs.judge_weight(P, 0.0053, rng=np.random.default_rng(i), allow_same=False) for i in range(30)}
    assert forced == {"heavier", "lighter"}


def test_effort_and_difficulty_of_a_trial():
    res = simulate(P, ConstantMass(0.5), VirtualSubject(0), 5.0)
    effort, difficulty = trial_effort_and_difficulty(res, P)
    assert effort == pytest.approx(trial_metrics(res).peak_load_force - P.resistance, abs=1e-15)
    moving = np.abs(res.v) > 0.05 * np.abs(res.v).max()
    assert difficulty == pytest.approx(np.mean(np.abs(res.force[moving]) / 0.5), rel=1e-12)
    # a box that never moves has no difficulty
    still = simulate(P, ConstantMass(0.5), VirtualSubject(0, onset=9.0), 1.0)
    assert trial_effort_and_difficulty(still, P) == (0.0, 0.0)


def test_each_subject_has_an_optimal_inertia():
    # effort (the inertial peak force) grows with m1, difficulty (|f| / m1) falls with it: the true
    # objective of a subject peaks at an interior m1, and heavier m2 moves it up
    grid = (0.35, 0.5, 1.0, 2.0, 3.0)  # all in the stable region at m2 = 0.09
    optima = {}
    for m2 in (0.03, 0.09):
        p = AssistParams(m2=m2)
        subjects = [VirtualSubject(s) for s in range(6)]
        b = simulate_batch(p, [ConstantMass(m1) for m1 in grid for _ in subjects], subjects * len(grid), 5.0,
                           return_signals=True)  # fmt: skip
        objective = np.array([vs.maneuverability_latent(r, p) for vs, r in zip(subjects * len(grid), b.signals)])
        per_subject = objective.reshape(len(grid), len(subjects))
        optima[m2] = np.array(grid)[per_subject.argmax(axis=0)]
        assert per_subject[0].mean() < per_subject.max(axis=0).mean() > per_subject[-1].mean()
    assert np.mean(optima[0.09]) >= np.mean(optima[0.03])
    vs = VirtualSubject(0)
    latent = vs.assist_objective(P, ConstantMass(1.0))
    assert latent == vs.maneuverability_latent(simulate(P, ConstantMass(1.0), vs, 5.0), P)
    assert vs.assist_objective(AssistParams(stroke=0.05), ConstantMass(0.5)) == -math.inf


def test_pse_is_about_18_percent_of_m2_g_and_size_free():
    # Fig. 8: 0.052 N against m2 g = 0.2943 N, for every box (F(2,18) < 1)
    by_box = {box: [VirtualSubject(s, box).pse_kg(P) for s in range(10)] for box in ("large", "medium", "small")}
    assert by_box["large"] == by_box["medium"] == by_box["small"]
    assert np.mean(by_box["medium"]) * P.g == pytest.approx(0.052, rel=0.05)
    vs = VirtualSubject(3)
    # the PSE is the median of the subject's perceived weight; the JND its 75 % point
    draws = np.array([vs.perceived_weight_kg(P, rng=np.random.default_rng(i)) for i in range(4000)])
    assert np.median(draws) == pytest.approx(vs.pse_kg(P), rel=0.01)
    assert np.quantile(draws, 0.75) - vs.pse_kg(P) == pytest.approx(vs.jnd_kg(P), rel=0.08)
