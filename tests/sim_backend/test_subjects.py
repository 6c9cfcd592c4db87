"""Virtual subjects: calibration of the default cohort (Tables 3-4) and the instruments."""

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
)

P = AssistParams(m2=0.03)
# Table 4: mean (SD) peak velocity, m/s
TABLE4 = {
    (0.5, "large"): (0.1497, 0.0149),
    (0.5, "medium"): (0.1345, 0.0157),
    (0.5, "small"): (0.1098, 0.0121),
    (1.0, "large"): (0.1557, 0.0209),
    (1.0, "medium"): (0.1399, 0.0122),
    (1.0, "small"): (0.1176, 0.0119),
}
N_SUBJECTS = 10


@pytest.fixture(scope="module")
def cohort_metrics():
    keys = list(TABLE4)
    subjects, laws = [], []
    for m1, box in keys:
        for s in range(N_SUBJECTS):
            subjects.append(VirtualSubject(s, box))
            laws.append(ConstantMass(m1))
    b = simulate_batch(P, laws, subjects, 5.0)
    assert not b.faulted.any()
    out = {}
    for j, key in enumerate(keys):
        rows = b.metrics[j * N_SUBJECTS : (j + 1) * N_SUBJECTS]
        out[key] = {
            name: float(rows[name].mean()) for name in ("peak_velocity", "peak_load_force", "peak_acceleration")
        }
    return out


@pytest.mark.parametrize("key", list(TABLE4))
def test_mean_peak_velocity_within_one_sd_of_table4(cohort_metrics, key):
    mean, sd = TABLE4[key]
    assert abs(cohort_metrics[key]["peak_velocity"] - mean) <= sd


def test_peak_load_force_orderings_of_table3(cohort_metrics):
    for m1 in (0.5, 1.0):
        plf = [cohort_metrics[(m1, b)]["peak_load_force"] for b in ("large", "medium", "small")]
        assert plf[0] > plf[1] > plf[2]
    for b in ("large", "medium", "small"):
        assert cohort_metrics[(1.0, b)]["peak_load_force"] >= cohort_metrics[(0.5, b)]["peak_load_force"]


def test_subject_is_deterministic_and_same_person_across_boxes():
    a, b = VirtualSubject(5, "large"), VirtualSubject(5, "large")
    assert a.parameters == b.parameters
    small = a.with_box("small")
    assert small.parameters["stiffness"] == a.parameters["stiffness"]
    assert small.parameters["reach_distance"] < a.parameters["reach_distance"]
    custom = VirtualSubject(5, Box("huge", 30, 10, 10), stiffness=300.0)
    assert custom.parameters["stiffness"] == 300.0
    assert custom.parameters["reach_distance"] <= 0.16
    with pytest.raises(ValueError, match="box"):
        VirtualSubject(0, "tiny")
    with pytest.raises(ValueError, match="override"):
        VirtualSubject(0, spring=1.0)


def test_force_before_onset_is_zero_at_rest_and_plan_is_in_range():
    vs = VirtualSubject(2)
    assert vs.force(0.0, 0.0, 0.0) == 0.0
    p = vs.parameters
    assert 0.10 <= p["reach_distance"] <= 0.16 and 1.7 <= p["reach_duration"] <= 2.0
    assert vs.release_time + p["release_ramp"] < 5.0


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


def test_maneuverability_falls_with_m2_and_m1_like_table2():
    subjects = [VirtualSubject(s) for s in range(10)]

    def mean_score(m1, m2):
        p, law = AssistParams(m2=m2), ConstantMass(m1)
        b = simulate_batch(p, law, subjects, 5.0, return_signals=True)
        return np.mean([vs.rate_maneuverability(r, p, law, rng=vs.seed) for vs, r in zip(subjects, b.signals)])

    best, heavy_m1, heavy_m2, worst = (
        mean_score(0.5, 0.03),
        mean_score(2.0, 0.03),
        mean_score(0.5, 0.09),
        mean_score(2.0, 0.09),
    )
    assert best >= 1.8  # Table 2: +2.00
    assert best > heavy_m1 > worst and best > heavy_m2 > worst
    assert worst < 0  # Table 2: (2.0, 0.09) scores negative


def test_perceived_weight_about_18_percent_of_m2_and_size_free():
    rng = np.random.default_rng(0)
    by_box = {}
    for box in ("large", "medium", "small"):
        subjects = [VirtualSubject(s, box) for s in range(10)]
        by_box[box] = np.mean([vs.perceived_weight_kg(P, rng=rng) for vs in subjects for _ in range(20)])
    overall = np.mean(list(by_box.values())) * P.g
    assert overall == pytest.approx(0.052, rel=0.08)  # Fig. 8: ~0.052 N
    assert max(by_box.values()) / min(by_box.values()) < 1.05
