"""simulate / simulate_batch: outputs, the exponential law, faults, stability region, flush rule."""

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from sim_backend import (
    AssistParams,
    ConstantMass,
    ExponentialMass,
    ForceTrace,
    SimResult,
    VirtualSubject,
    kernel,
    simulate,
    simulate_batch,
    trial_metrics,
)
from sim_backend.params import loop_spectral_radius

P = AssistParams()


def test_outputs_have_n_plus_one_samples_and_definitions():
    f = np.linspace(0, 1, 300)
    res = simulate(P, ConstantMass(0.5), ForceTrace(f), duration=0.5)
    assert len(res.t) == 501 and res.fault is None
    assert_allclose(res.t, np.arange(501) * P.dt, rtol=0, atol=0)
    assert_array_equal(res.force[:300], f)
    assert_array_equal(res.force[300:], 0.0)  # past the end of the trace the force is 0
    assert_allclose(res.vc, res.vd + P.gain * (res.xd - res.x), rtol=0, atol=1e-15)
    assert_allclose(res.a, (res.vc - res.v) / P.servo_tau, rtol=0, atol=1e-12)
    assert_array_equal(res.m1, 0.5)
    for name in ("t", "force", "xd", "vd", "x", "v", "vc", "m1", "a"):
        assert getattr(res, name).dtype == np.float64


def test_exponential_law_triggers_on_first_command_above_threshold():
    law = ExponentialMass(final=0.5, amplitude=6.0, rate=6.0, threshold=0.01)
    f = np.full(3000, 1.0)
    res = simulate(P, law, ForceTrace(f), duration=2.0)
    k_on = int(np.argmax(np.abs(res.vc) > law.threshold))
    assert np.all(np.abs(res.vc[:k_on]) <= law.threshold)
    assert res.t_on == res.t[k_on]
    assert_array_equal(res.m1[:k_on], law.final + law.amplitude)
    expected = law.final + law.amplitude * np.exp(-law.rate * (res.t[k_on:] - res.t_on))
    assert_allclose(res.m1[k_on:], expected, rtol=1e-14)
    assert_allclose(res.m1[k_on:], law.m1(res.t[k_on:], res.t_on), rtol=1e-14)


def test_constant_law_never_triggers():
    res = simulate(P, ConstantMass(1.0), ForceTrace(np.ones(100)), 0.2)
    assert res.t_on is None


def test_non_finite_state_faults_with_truncated_arrays():
    res = simulate(P, ConstantMass(0.5), ForceTrace([1e308] * 10), duration=1.0)
    assert res.fault is not None and res.fault.reason == "non-finite state"
    assert res.fault.step == 1 and res.fault.time == pytest.approx(P.dt)
    assert len(res.t) == 1 and np.all(np.isfinite(res.as_dict()["x"]))
    assert trial_metrics(res).faulted


def test_stroke_exceeded_faults_without_exception():
    res = simulate(P, ConstantMass(0.5), ForceTrace(np.full(5001, 5.0)), duration=5.0)
    assert res.fault is not None and res.fault.reason == "stroke exceeded"
    assert len(res.t) == res.fault.step  # samples 0..step-1, all inside the stroke
    assert np.all(np.abs(res.x) <= P.stroke)
    assert 0.2 < res.fault.time < 0.35


@pytest.mark.parametrize(
    "params",
    [
        AssistParams(gain=2100.0),  # G*dt = 2.1 > 2.034 (dt/tau = 0.1)
        AssistParams(servo_tau=3e-4),  # dt/tau = 3.3 > 2.785, no G is stable
        AssistParams(v_eps=1e-5),  # resistance slope * dt = 58.9 > 2.785
    ],
)
def test_outside_stable_region_faults(params):
    vs = VirtualSubject(1)
    res = simulate(params, ConstantMass(0.5), vs, duration=5.0)
    assert res.fault is not None and res.fault.reason.startswith("unstable")
    assert res.fault.step == 0 and len(res.t) == 1


def test_stable_region_boundary_is_real():
    # Just inside (G*dt = 1.95) an open-loop trial runs; outside (2.5) the loop
    # diverges when the kernel is run without the pre-check (it then faults on its own).
    # (A closed-loop subject adds its own loop; near the boundary that one can diverge.)
    inside = AssistParams(gain=1950.0)
    assert loop_spectral_radius(inside.gain, inside.servo_tau, inside.dt) < 1
    f = np.r_[np.zeros(100), np.full(200, 0.5)]
    res = simulate(inside, ConstantMass(0.5), ForceTrace(f), 5.0)
    assert res.fault is None
    outside = AssistParams(gain=2500.0)
    assert loop_spectral_radius(outside.gain, outside.servo_tau, outside.dt) > 1.01
    out = np.empty((9, 5001))
    m, code, step, _ = kernel.run_trial(outside.vector(), ConstantMass(0.5).vector(), 0, f, np.zeros(8), 5000, out)
    assert code in (kernel.FAULT_NONFINITE, kernel.FAULT_STROKE) and m < 5001


def test_states_never_subnormal_after_release():
    # Flush rule: states below 1e-200 in magnitude are set to exactly 0.0.
    res = simulate(P, ConstantMass(0.5), VirtualSubject(4, "small"), duration=5.0)
    for name in ("xd", "vd", "x", "v", "vc", "a"):
        arr = np.abs(getattr(res, name))
        assert np.all((arr == 0.0) | (arr >= 1e-200)), name
    assert res.vd[-1] == 0.0


def test_batch_metrics_equal_single_runs_and_flag_faults():
    subs = [VirtualSubject(s, box) for s, box in zip(range(4), ("large", "medium", "small", "medium"))]
    laws = [ConstantMass(0.5), ExponentialMass(1.0, 6.0, 6.0), ConstantMass(2.0), ConstantMass(1.0)]
    params = [P, P, AssistParams(m2=0.09), AssistParams(gain=2100.0)]
    sources = subs[:3] + [ForceTrace(np.ones(50))]
    b = simulate_batch(params, laws, sources, 5.0, return_signals=True)
    assert len(b) == 4
    assert list(b.faulted) == [False, False, False, True]
    assert b.metrics["fault_code"][3] == kernel.FAULT_UNSTABLE
    b2 = simulate_batch(params, laws, sources, 5.0)
    assert b2.signals is None
    for i in range(4):
        res = simulate(params[i], laws[i], sources[i], 5.0)
        assert_array_equal(res.x, b.signals[i].x)
        m = trial_metrics(res).as_dict()
        for key in ("peak_load_force", "peak_velocity", "peak_acceleration", "time_peak_displacement"):
            assert b2.metrics[key][i] == m[key]
            assert b.metrics[key][i] == m[key]
    assert set(b2.as_dict()) >= {"peak_load_force", "fault_code", "t_on"}


def test_batch_broadcasts_and_rejects_mismatched_lists():
    b = simulate_batch(P, ConstantMass(0.5), [VirtualSubject(s) for s in range(3)], 5.0)
    assert len(b) == 3 and not b.faulted.any()
    with pytest.raises(ValueError, match="equal lengths"):
        simulate_batch([P, P], ConstantMass(0.5), [VirtualSubject(0)] * 3)


def test_from_samples_and_metrics_on_recording(tmp_path):
    res = simulate(P, ConstantMass(0.5), VirtualSubject(0), 5.0)
    rec = SimResult.from_samples(force=list(res.force), x=list(res.x), v=list(res.v), a=list(res.a), dt=P.dt)
    assert np.isnan(rec.xd).all()
    assert trial_metrics(rec).as_dict() == trial_metrics(res).as_dict()
    m = trial_metrics(res)
    assert m.lag_plf_to_peak_displacement == pytest.approx(m.time_peak_displacement - m.time_peak_load_force)
    path = tmp_path / "trial.csv"
    res.to_csv(path)
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    assert data.shape == (5001, 9)
    assert_array_equal(data[:, 4], res.x)
