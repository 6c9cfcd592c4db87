"""Stimulus fidelity of a trial (sim_backend/fidelity.py): identified against the simulated rig's known model."""

import json
import math

import numpy as np
import pytest

from sim_backend import (
    NOT_ENOUGH_MOTION,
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
