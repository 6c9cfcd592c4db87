"""Rig profile validation and the A/D, counter and D/A conversions (rig_calibration.py)."""

import math

import pytest

from sim_backend.rig_calibration import Calibration, RigProfile


def test_profile_round_trips_through_dict():
    p = RigProfile(name="rig-2", force_gain_n_per_v=-12.5, metres_per_count=2.5e-6, tare_samples=50)
    assert RigProfile.from_dict(p.to_dict()) == p


@pytest.mark.parametrize(
    "field, value, rule",
    [
        ("name", "", "non-empty"),
        ("force_gain_n_per_v", 0.0, "non-zero"),
        ("metres_per_count", float("nan"), "finite"),
        ("velocity_v_per_mps", 0, "non-zero"),
        ("command_limit_v", -1.0, "> 0"),
        ("tare_samples", -1, "0..100000"),
        ("tare_samples", 2.5, "integer"),
        ("zero_position_at_start", 1, "boolean"),
    ],
)
def test_profile_rejects_bad_field_naming_it(field, value, rule):
    with pytest.raises(ValueError) as err:
        RigProfile(**{field: value})
    assert str(err.value).startswith(field) and rule in str(err.value)


def test_profile_rejects_unknown_field():
    with pytest.raises(ValueError, match="^gain: unknown"):
        RigProfile.from_dict({"gain": 1.0})


def test_tare_and_conversions_invert_the_emulator_side():
    cal = Calibration(RigProfile(force_gain_n_per_v=10.0, metres_per_count=1e-6))
    offset = 0.137
    assert cal.tare([offset - 0.01, offset, offset + 0.01]) == pytest.approx(offset, abs=1e-15)
    # reference: f = gain * (volts - offset); tolerance: one rounding of each operation
    assert cal.force_n(cal.force_raw(2.5, offset)) == pytest.approx(2.5, rel=1e-12)
    cal.set_origin(cal.counts_raw(0.0, 5000))
    assert cal.position_m(cal.counts_raw(0.1234567, 5000)) == pytest.approx(0.123457, abs=1e-12)
    assert cal.velocity_mps(cal.command_v(0.2)) == pytest.approx(0.2, rel=1e-15)


def test_command_is_clamped_and_counted():
    cal = Calibration(RigProfile(velocity_v_per_mps=20.0, command_limit_v=10.0))
    assert cal.command_v(0.4) == pytest.approx(8.0)
    assert cal.clamped == 0
    assert cal.command_v(0.6) == 10.0
    assert cal.command_v(-1.0) == -10.0
    assert cal.command_v(math.inf) == 0.0  # never send a non-finite value to the D/A
    assert cal.clamped == 3
    assert cal.to_dict()["clamped_commands"] == 3
