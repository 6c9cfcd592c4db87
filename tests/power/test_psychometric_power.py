"""Power of the staircase preset's PSE and JND tests: virtual observers run the staircases of every condition."""

from __future__ import annotations

import math

import pytest

from app.power.engine import ProtocolSimulator, run_in_process
from app.protocols import get_preset

pytestmark = pytest.mark.nodb

PRESET = get_preset("weight-jnd-staircase")


def _by_name(out):
    return {t["name"]: t for t in out["tests"]}


def test_with_no_effect_each_pse_and_jnd_test_rejects_at_about_alpha():
    studies, alpha = 200, 0.05
    out = run_in_process(ProtocolSimulator(PRESET), sizes=[10], studies=studies, seed=5, alpha=alpha).as_json()
    psychometric = [t for t in out["tests"] if t["measure"] in ("pse_kg", "jnd_kg")]
    assert len(psychometric) == 6
    # Tolerance: 3 Monte Carlo SDs of a rate of 0.05 over 200 studies (0.046).
    tolerance = 3 * math.sqrt(alpha * (1 - alpha) / studies)
    for test in psychometric:
        (cell,) = test["by_n"]
        assert abs(cell["power"] - alpha) <= tolerance, (test["name"], cell["power"])
        assert cell["expected_ci_width"] is not None  # every study could compute it
    assert out["pse_shift"] == 0.0
    assert not any("not computable" in note for note in out["notes"])


def test_power_of_the_pse_difference_between_mass_sets_rises_with_n():
    # An assumed PSE 2 % higher at (1.0, 0.03) than at (0.5, 0.03): about 0.3 JND.
    sim = ProtocolSimulator(PRESET, pse_shift=0.02)
    out = _by_name(run_in_process(sim, sizes=[4, 8, 16], studies=100, seed=11, alpha=0.05).as_json())
    m1 = [b["power"] for b in out["PSE (kg): m1_kg × size (repeated measures) — m1_kg"]["by_n"]]
    assert m1[0] < m1[1] < m1[2] and m1[2] >= 0.7, m1
    # The box still has no effect: its rejection rate stays near alpha (3 Monte Carlo SDs over 100 studies: 0.065).
    size = [b["power"] for b in out["PSE (kg): m1_kg × size (repeated measures) — size"]["by_n"]]
    assert max(size) <= 0.05 + 0.065, size
