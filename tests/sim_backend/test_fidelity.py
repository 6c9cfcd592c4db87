"""Stimulus fidelity of a trial (sim_backend/fidelity.py): identified against the simulated rig's known model."""

import json
import math

import numpy as np
import pytest

from sim_backend import (
    NOT_ENOUGH_MOTION,
    NOT_IDENTIFIABLE,
    AssistParams,
    ConstantMass,
    ExponentialMass,
    FidelityThresholds,
    ForceTrace,
    SimResult,
    VirtualSubject,
    estimate_fidelity,
    simulate,
)
from sim_backend.subjects import default_cohort_subjects

PARAMS = AssistParams()
LAWS = {
    "constant": ConstantMass(0.5),
    "exponential": ExponentialMass(final=0.5, amplitude=6.0, rate=6.0),
}
SEEDS = (0, 1, 2, 3)  # virtual subjects of the default cohort


def _command_to_velocity_lag_ms(res):
    """Reference: the lag of the measured velocity behind the command, by direct cross-correlation."""
    n = len(res)
    lags = np.arange(0, 60)
    c = np.array([res.vc[: n - k] @ res.v[k:] for k in lags])
    i = int(np.argmax(c))
    y0, y1, y2 = c[i - 1 : i + 2]
    return (i + 0.5 * (y0 - y2) / (y0 - 2 * y1 + y2)) * PARAMS.dt * 1e3


@pytest.mark.parametrize("box", ["small", "medium", "large"])
@pytest.mark.parametrize("law_name", sorted(LAWS))
def test_simulated_rig_renders_the_commanded_dynamics(box, law_name):
    law = LAWS[law_name]
    for seed in SEEDS:
        res = simulate(PARAMS, law, VirtualSubject(seed, box=box), 5.0)
        fid = estimate_fidelity(res, PARAMS, law)
        # reference: the model's own m1 and resistance mu*m2*g; tolerance 3 %
        assert fid.apparent_m1_kg == pytest.approx(law.min_m1, rel=0.03), seed
        assert fid.apparent_friction_n == pytest.approx(PARAMS.resistance, rel=0.03), seed
        # the slider trails the command by the servo's known lag, servo_tau + dt/2 (the
        # command is held over the step) ...
        servo_lag_ms = (PARAMS.servo_tau + PARAMS.dt / 2) * 1e3
        assert _command_to_velocity_lag_ms(res) == pytest.approx(servo_lag_ms, abs=2.0), seed
        # ... which the servo model accounts for: no latency beyond it
        assert abs(fid.latency_ms) <= 2.0, seed
        assert not fid.flagged, fid.reasons
        if law_name == "exponential":
            assert fid.apparent_amplitude_kg == pytest.approx(law.amplitude, rel=0.03), seed
            assert fid.apparent_rate_per_s == pytest.approx(law.rate, rel=0.05), seed
        else:
            assert fid.apparent_amplitude_kg is None and fid.apparent_rate_per_s is None


@pytest.mark.parametrize(
    "result",
    [
        simulate(PARAMS, ConstantMass(0.5), ForceTrace([0.0] * 3000), 3.0),  # motionless
        simulate(PARAMS, ConstantMass(0.5), ForceTrace([1.0] * 50), 0.05),  # too short
        SimResult.from_samples(force=[math.nan], x=[0.0], v=[0.0], a=[0.0]),  # faulted at step 0
        SimResult.from_samples(force=[0.0] * 10, x=[0.0] * 10, v=[0.0] * 10, a=[0.0] * 10),  # no vc, m1
    ],
)
def test_trials_without_motion_are_not_flagged_and_stay_json_safe(result):
    fid = estimate_fidelity(result, PARAMS, ExponentialMass(0.5, 6.0, 6.0), loop_counts={"misses": 0})
    assert fid.reasons == (NOT_ENOUGH_MOTION,) and not fid.flagged
    assert fid.apparent_m1_kg is None and fid.apparent_friction_n is None
    d = fid.to_dict()
    json.dumps(d, allow_nan=False)
    assert set(d) >= {"apparent_m1_kg", "apparent_friction_n", "latency_ms", "tracking_rms", "late_samples"}
    assert d["flagged"] is False and d["reasons"] == [NOT_ENOUGH_MOTION]


def test_a_mass_error_in_the_samples_is_flagged_with_its_reason():
    law = ConstantMass(0.5)
    res = simulate(PARAMS, law, VirtualSubject(1), 5.0)
    # the protocol commanded 0.5 kg but the rig rendered this trial's motion for 0.62 kg
    fid = estimate_fidelity(res, PARAMS, ConstantMass(0.5 / 1.24), thresholds=FidelityThresholds())
    assert fid.flagged
    assert any(r.startswith("apparent m1") and "above the commanded 0.40 kg (limit 10 %)" in r for r in fid.reasons)


def test_late_samples_come_from_the_loop_counts():
    law = ConstantMass(0.5)
    res = simulate(PARAMS, law, VirtualSubject(1), 5.0)
    assert estimate_fidelity(res, PARAMS, law).late_samples is None
    ok = estimate_fidelity(res, PARAMS, law, loop_counts={"misses": 3, "late": 1})
    assert ok.late_samples == 3 and not ok.flagged
    bad = estimate_fidelity(res, PARAMS, law, loop_counts={"misses": 21})
    assert bad.flagged and bad.reasons == ("21 late or missed samples, over the limit of 20",)


def test_thresholds_from_a_protocol_name_the_bad_field():
    assert FidelityThresholds.from_dict({"latency_ms": 15}).latency_ms == 15.0
    with pytest.raises(ValueError, match="m1_rel: must be a number > 0"):
        FidelityThresholds.from_dict({"m1_rel": -1})
    with pytest.raises(ValueError, match="lag: not a fidelity threshold"):
        FidelityThresholds.from_dict({"lag": 1})
    assert np.isclose(FidelityThresholds().to_dict()["m1_rel"], 0.1)


# The sweep of issue 14: every default-cohort subject × box × m2 × law on the simulated rig.
SWEEP_LAWS = (ConstantMass(0.5), ConstantMass(2.0), ExponentialMass(final=0.5, amplitude=6.0, rate=6.0))
SWEEP_M2 = (0.03, 0.06, 0.09)


def _sweep(duration):
    for vs in default_cohort_subjects(10):
        for box in ("small", "medium", "large"):
            for m2 in SWEEP_M2:
                params = AssistParams(m2=m2)
                for law in SWEEP_LAWS:
                    res = simulate(params, law, vs.with_box(box), duration)
                    yield (vs.seed, box, m2, law), params, law, estimate_fidelity(res, params, law)


def test_a_clean_five_second_trial_of_the_default_cohort_is_never_flagged():
    n = 0
    for key, params, law, fid in _sweep(5.0):
        n += 1
        assert fid.identifiable and not fid.flagged, (key, fid.reasons)
        # tolerance 3 % (the evidence): measured 1.8 % at most for m1, 0.3 % for c
        assert fid.apparent_m1_kg == pytest.approx(law.min_m1, rel=0.03), key
        assert fid.apparent_friction_n == pytest.approx(params.resistance, rel=0.03), key
        if isinstance(law, ExponentialMass):
            assert fid.apparent_amplitude_kg == pytest.approx(law.amplitude, rel=0.03), key
    assert n == 270


@pytest.mark.parametrize("duration", [1.0, 1.5, 3.0])
def test_a_short_trial_is_identified_or_says_it_cannot_be_never_flagged(duration):
    # A trial that ends while the slider still speeds up (1 s: the push has only begun;
    # 1.5 s and 3 s: an exponential law's decay has not settled) cannot tell the
    # inertia from the resistance: its fit took up the slider's tracking error, 25 %
    # low at worst, and flagged clean trials. It says so instead; the trials it does
    # identify are within 5 % (measured 4.7 % at most, at 1.5 s).
    counts = {True: 0, False: 0}
    for key, params, law, fid in _sweep(duration):
        assert not fid.flagged, (key, fid.reasons)
        counts[fid.identifiable] += 1
        if fid.identifiable:
            assert fid.apparent_m1_kg == pytest.approx(law.min_m1, rel=0.05), key
            assert fid.apparent_friction_n == pytest.approx(params.resistance, rel=0.05), key
        elif fid.reasons != (NOT_ENOUGH_MOTION,):
            assert fid.reasons == (NOT_IDENTIFIABLE,) and fid.apparent_m1_kg is None, key
            assert fid.to_dict()["identifiable"] is False
    if duration == 1.0:
        assert counts[True] == 0
    else:
        assert counts[True] > 0 and counts[False] > 0
