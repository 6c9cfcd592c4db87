"""Parameter and mass-law validation, serialisation, stability region."""

import pytest

from sim_backend import AssistParams, ConstantMass, ExponentialMass, law_from_dict, stability_report
from sim_backend.params import loop_spectral_radius


def test_defaults_follow_domain():
    p = AssistParams()
    assert (p.m2, p.gain, p.servo_tau, p.mu, p.v_eps, p.g, p.dt, p.stroke) == (
        0.03,
        50.0,
        0.01,
        1.0,
        1e-3,
        9.81,
        1e-3,
        0.3,
    )
    assert p.resistance == pytest.approx(0.2943)
    assert AssistParams.from_dict(p.to_dict()) == p


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"m2": 0.0}, "m2 must be > 0"),
        ({"dt": -1e-3}, "dt must be > 0"),
        ({"gain": 0.0}, "gain must be > 0"),
        ({"servo_tau": 0.0}, "servo_tau must be > 0"),
        ({"v_eps": 0.0}, "v_eps must be > 0"),
        ({"mu": -1.0}, "mu must be >= 0"),
        ({"stroke": 0.0}, "stroke must be > 0"),
        ({"g": float("nan")}, "g must be a finite number"),
    ],
)
def test_params_validation_names_field_and_rule(kwargs, message):
    with pytest.raises(ValueError, match=message):
        AssistParams(**kwargs)


def test_laws_validate_and_roundtrip():
    with pytest.raises(ValueError, match="m1 must be > 0"):
        ConstantMass(0.0)
    with pytest.raises(ValueError, match="final must be > 0"):
        ExponentialMass(final=0.0, amplitude=6.0, rate=6.0)
    with pytest.raises(ValueError, match="amplitude must be >= 0"):
        ExponentialMass(final=0.5, amplitude=-1.0, rate=6.0)
    c = ConstantMass(0.5)
    e = ExponentialMass(final=1.0, amplitude=6.0, rate=6.0)
    assert c.to_dict() == {"kind": "constant", "m1": 0.5}
    assert e.to_dict() == {"kind": "exponential", "final": 1.0, "amplitude": 6.0, "rate": 6.0, "threshold": 0.01}
    assert law_from_dict(c.to_dict()) == c and law_from_dict(e.to_dict()) == e
    with pytest.raises(ValueError, match="kind"):
        law_from_dict({"kind": "linear"})


def test_stability_region():
    assert stability_report(AssistParams(), ConstantMass(0.5)) == (True, "")
    assert loop_spectral_radius(50.0, 0.01, 1e-3) == pytest.approx(0.95246, abs=1e-5)
    # boundary G*dt ~ 2.034 at dt/tau = 0.1
    assert loop_spectral_radius(2030.0, 0.01, 1e-3) < 1 < loop_spectral_radius(2040.0, 0.01, 1e-3)
    ok, why = stability_report(AssistParams(servo_tau=3e-4))
    assert not ok and "servo loop" in why
    ok, why = stability_report(AssistParams(v_eps=1e-5), ConstantMass(0.5))
    assert not ok and "resistance" in why
