"""The power engine: the report's tests, seeds by SHA-256, and the same result wherever it runs."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from app.power.cluster import PowerCancelled, run_power
from app.power.engine import ProtocolSimulator, power_interval, run_in_process, study_seed
from app.protocols import Protocol, get_preset
from tests.power.helpers import law_protocol, set_protocol
from tests.sessions.helpers import adaptive_protocol

pytestmark = pytest.mark.nodb


def test_study_seeds_are_sha256_of_the_seed_and_the_index():
    digest = hashlib.sha256(b"assistlab-power:42:7").digest()
    assert study_seed(42, 7) == int.from_bytes(digest[:8], "big") >> 1
    assert len({study_seed(42, i) for i in range(1000)}) == 1000


def test_the_tests_are_the_reports():
    exp1 = ProtocolSimulator(get_preset("rahman2011-exp1"))
    # Experiment 1: m1 × m2 × size for each motion measure (7 effects × 3), the perceived weight's size ANOVA
    assert exp1.within == ["m1_kg", "m2_kg", "size"]
    effects = [t.effect for t in exp1.tests if t.measure == "peak_load_force"]
    assert effects == [
        "m1_kg",
        "m2_kg",
        "size",
        "m1_kg × m2_kg",
        "m1_kg × size",
        "m2_kg × size",
        "m1_kg × m2_kg × size",
    ]
    assert [t.name for t in exp1.tests if t.measure == "perceived_weight_kg"] == [
        "Perceived weight (kg): size × subject (randomized block) — size"
    ]
    assert len(exp1.tests) == 22
    exp2 = ProtocolSimulator(get_preset("rahman2011-exp2"))
    # Experiment 2: the laws are one factor; each law is compared with the set of its final m1, per box
    assert exp2.within == ["mass", "size"]
    paired = [t for t in exp2.tests if t.kind == "paired"]
    assert len(paired) == 2 * 3 * 3
    assert paired[0].effect == "1.a vs m1=0.5, m2=0.03 (large)"


def test_power_of_a_large_effect_and_of_no_effect():
    """m2 moves the peak load force a lot; the box's size does not move the perceived weight."""
    sim = ProtocolSimulator(set_protocol())
    out = run_in_process(sim, sizes=[6], studies=120, seed=3, alpha=0.05).as_json()
    tests = {t["name"]: t for t in out["tests"]}
    plf_m2 = tests["Peak load force (N): m2_kg × size (repeated measures) — m2_kg"]["by_n"][0]
    assert plf_m2["power"] > 0.95 and plf_m2["studies"] == 120
    null = tests["Perceived weight (kg): size × subject (randomized block) — size"]["by_n"][0]
    # no size effect in the cohort's perceived weight (the chapter's F(2, 18) < 1): power = alpha
    assert null["ci"][0] <= 0.05 <= null["ci"][1]
    assert null["power"] < 0.15
    assert null["expected_ci_width"] > 0


def test_power_grows_with_n_and_intervals_narrow():
    sim = ProtocolSimulator(law_protocol())
    out = run_in_process(sim, sizes=[3, 12], studies=40, seed=9, alpha=0.05).as_json()
    paired = [t for t in out["tests"] if t["effect"].startswith("1.a") and t["measure"] == "peak_load_force"]
    for t in paired:
        small, large = t["by_n"]
        assert large["power"] >= small["power"]
        assert large["expected_ci_width"] < small["expected_ci_width"]


def test_same_seed_same_result_and_another_seed_another():
    sim = ProtocolSimulator(law_protocol())
    a = run_in_process(sim, sizes=[4], studies=10, seed=1, alpha=0.05).as_json()
    b = run_in_process(sim, sizes=[4], studies=10, seed=1, alpha=0.05).as_json()
    c = run_in_process(sim, sizes=[4], studies=10, seed=2, alpha=0.05).as_json()
    assert a == b
    widths = lambda r: [x["expected_ci_width"] for t in r["tests"] for x in t["by_n"]]  # noqa: E731
    assert widths(a) != widths(c)
    assert a["seed"] == 1 and a["studies"] == 10


def test_the_monte_carlo_interval_is_clopper_pearson():
    lo, hi = power_interval(8, 10)
    # Clopper-Pearson 95 % for 8/10 (scipy.stats.binomtest(...).proportion_ci(method="exact"))
    np.testing.assert_allclose((lo, hi), (0.4439, 0.9748), atol=1e-4)


def test_a_cancel_stops_the_run():
    sim = ProtocolSimulator(law_protocol())
    seen = []
    with pytest.raises(PowerCancelled):
        run_power(
            sim,
            sizes=[3],
            studies=100,
            seed=1,
            alpha=0.05,
            progress=lambda d, t: seen.append(d),
            cancelled=lambda: True,
        )
    assert seen == [10]


def test_the_staircase_preset_gets_its_motion_measures_and_its_pse_and_jnd_tests():
    sim = ProtocolSimulator(get_preset("weight-jnd-staircase"))
    assert sim.within == ["m1_kg", "size"]
    measures = {"peak_load_force", "peak_velocity", "peak_acceleration", "pse_kg", "jnd_kg"}
    assert {t.measure for t in sim.tests} == measures
    assert [t.name for t in sim.tests if t.measure == "pse_kg"] == [
        "PSE (kg): m1_kg × size (repeated measures) — m1_kg",
        "PSE (kg): m1_kg × size (repeated measures) — size",
        "PSE (kg): m1_kg × size (repeated measures) — m1_kg × size",
    ]
    assert any(n.startswith("PSE and JND: each virtual subject runs the protocol's staircase") for n in sim.notes)


def test_an_adaptive_protocol_it_cannot_read_a_pse_from_says_so():
    doc = get_preset("weight-jnd-staircase").model_dump(mode="json")
    doc["instruments"]["staircase"]["tracks"] = doc["instruments"]["staircase"]["tracks"][:1]
    sim = ProtocolSimulator(Protocol.model_validate(doc))
    assert "pse_kg" not in {t.measure for t in sim.tests}
    assert any("runs (PSE/JND) are not simulated" in n for n in sim.notes)


def test_quest_runs_give_their_posterior_pse_and_jnd_to_the_tests():
    sim = ProtocolSimulator(Protocol.model_validate(adaptive_protocol("quest", masses=2)))
    assert [t.name for t in sim.tests if t.measure in ("pse_kg", "jnd_kg")] == [
        "PSE (kg): m1_kg (repeated measures) — m1_kg",
        "JND (kg): m1_kg (repeated measures) — m1_kg",
    ]
    out = run_in_process(sim, sizes=[4], studies=3, seed=1, alpha=0.05).as_json()
    assert not any(note.startswith(("PSE (kg)", "JND (kg)")) for note in out["notes"])  # computed in every study
    assert any("are QUEST+'s posterior means" in note for note in out["notes"])
