"""The virtual subjects' true optima on the preset's search space: inside it, at places of their own.

Reference: docs/sim_backend.md ("Ratings and perceived weight") -- effort from the load
force against the control difficulty and the tremor jitter of a light box. The grid is
the optimizer's own log scale over the preset's ranges (17 x 13 points, medium box),
the 20 subjects those of ``assistlab optimize-check`` (seed 0: seeds 0-19).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from app.optimization import true_objective
from app.optimization.virtual import simulate_setting
from app.protocols import get_preset
from sim_backend import DEFAULT_COHORT, AssistParams, VirtualSubject

pytestmark = [pytest.mark.nodb, pytest.mark.slow]

N_M1, N_M2 = 17, 13


def _grid(protocol):
    (lo1, hi1), (lo2, hi2) = protocol.optimize.ranges["m1"], protocol.optimize.ranges["m2"]
    return np.geomspace(lo1, hi1, N_M1), np.geomspace(lo2, hi2, N_M2)


def _optimum(subject, protocol) -> tuple[int, int]:
    m1s, m2s = _grid(protocol)
    values = np.array(
        [[true_objective(subject, protocol, "medium", {"m1": float(a), "m2": float(b)}) for b in m2s] for a in m1s]
    )
    i, j = np.unravel_index(int(np.argmax(values)), values.shape)
    return int(i), int(j)


def _interior(i: int, j: int) -> bool:
    return 0 < i < N_M1 - 1 and 0 < j < N_M2 - 1


def test_every_subjects_optimum_is_inside_the_presets_space_and_they_spread():
    protocol = get_preset("rahman2011-optimize")
    m1s, m2s = _grid(protocol)
    optima = [_optimum(VirtualSubject(seed, "medium"), protocol) for seed in range(20)]
    assert all(_interior(i, j) for i, j in optima), [(m1s[i], m2s[j]) for i, j in optima]
    # the optima's m1 spread over more than a third of the range (log scale, as searched)
    spread = (max(i for i, _ in optima) - min(i for i, _ in optima)) / (N_M1 - 1)
    assert spread > 1 / 3, spread
    assert len(set(optima)) >= 5, optima


def test_without_the_tremor_jitter_light_settings_win():
    # the mechanism is what keeps the optimum off the light edges: for a cohort whose
    # tremor costs nothing, half of subjects 0-7 have their optimum on the light end of
    # m1 or of m2 (the same subjects' optima are all inside with it, above)
    protocol = get_preset("rahman2011-optimize")
    calm = dataclasses.replace(DEFAULT_COHORT, maneuver_jitter_weight=0.0)
    on_edge = [not _interior(*_optimum(VirtualSubject(seed, "medium", calm), protocol)) for seed in range(8)]
    assert sum(on_edge) >= 4, on_edge


def test_no_setting_of_the_presets_space_faults_the_rig():
    protocol = get_preset("rahman2011-optimize")
    m1s, m2s = _grid(protocol)
    corners = [(m1s[0], m2s[-1]), (m1s[0], m2s[0]), (m1s[1], m2s[-1])]
    for seed in range(20):
        subject = VirtualSubject(seed, "medium")
        for m1, m2 in corners:  # the light, resistant corner is where the rig's stability ends
            result, _, _ = simulate_setting(subject, protocol, {"m1": float(m1), "m2": float(m2)})
            assert result.fault is None, (seed, m1, m2, result.fault)


def test_the_jitter_is_nil_on_every_cell_of_table2_and_grows_for_a_light_free_box():
    # Table 2's sets (m1 >= 0.5 kg, m2 >= 0.03 kg) for subjects 0-9: no cost, so the
    # calibrated ratings stand; a light box with little resistance shakes
    for seed in range(10):
        subject = VirtualSubject(seed, "medium")
        for m1 in (0.5, 1.0, 1.5, 2.0):
            for m2 in (0.03, 0.06, 0.09):
                assert subject.jitter_cost(AssistParams(m2=m2), m1) == 0.0, (seed, m1, m2)
        assert subject.jitter_cost(AssistParams(m2=0.01), 0.35) > subject.jitter_cost(AssistParams(m2=0.01), 1.0) > 0.5
    at_target, _ = VirtualSubject(0, "medium").jitter(AssistParams(m2=0.01), 1.0)
    # e omega^2 / |K - m1 omega^2 + i B omega|, by hand for subject 0 (tolerance 1e-12 relative)
    p = VirtualSubject(0, "medium").parameters
    w = 2 * math.pi * p["tremor_frequency"]
    e = p["tremor_force"] - 0.01 * 9.81
    assert at_target == pytest.approx(e * w * w / abs(p["stiffness"] - w * w + 1j * p["damping"] * w), rel=1e-12)
