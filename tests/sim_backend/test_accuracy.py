"""Accuracy of the compiled kernel against references: RK4 order, solve_ivp, analytic cases."""

import math

import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
from scipy.integrate import solve_ivp

from sim_backend import AssistParams, ConstantMass, ExponentialMass, ForceTrace, simulate


def _m1(law, t, t_on):
    if isinstance(law, ConstantMass):
        return law.m1
    if t_on is None:
        return law.final + law.amplitude
    return law.final + law.amplitude * math.exp(-law.rate * (t - t_on))


def reference_run(p, law, forces, n, substeps):
    """Plain-Python sampled model (docs/model.md) with each step's integration split into
    `substeps` RK4 sub-steps over the same held force and command."""
    r = p.mu * p.m2 * p.g
    xd = vd = x = v = 0.0
    t_on = None
    xs, xds = [], []
    h = p.dt / substeps
    for k in range(n + 1):
        t = k * p.dt
        f = forces[k] if k < len(forces) else 0.0
        vc = vd + p.gain * (xd - x)
        if isinstance(law, ExponentialMass) and t_on is None and abs(vc) > law.threshold:
            t_on = t
        xs.append(x)
        xds.append(xd)
        if k == n:
            break
        for j in range(substeps):
            ts = t + j * h

            def fv(tt, vv):
                return (f - r * math.tanh(vv / p.v_eps)) / _m1(law, tt, t_on)

            k1x, k1v = vd, fv(ts, vd)
            k2x, k2v = vd + h * k1v / 2, fv(ts + h / 2, vd + h * k1v / 2)
            k3x, k3v = vd + h * k2v / 2, fv(ts + h / 2, vd + h * k2v / 2)
            k4x, k4v = vd + h * k3v, fv(ts + h, vd + h * k3v)
            xd += h * (k1x + 2 * k2x + 2 * k3x + k4x) / 6
            vd += h * (k1v + 2 * k2v + 2 * k3v + k4v) / 6
            tau = p.servo_tau
            s1x, s1v = v, (vc - v) / tau
            s2x, s2v = v + h * s1v / 2, (vc - (v + h * s1v / 2)) / tau
            s3x, s3v = v + h * s2v / 2, (vc - (v + h * s2v / 2)) / tau
            s4x, s4v = v + h * s3v, (vc - (v + h * s3v)) / tau
            x += h * (s1x + 2 * s2x + 2 * s3x + s4x) / 6
            v += h * (s1v + 2 * s2v + 2 * s3v + s4v) / 6
    return np.array(xds), np.array(xs)


def smooth_force(t):
    return 0.35 + 0.5 * np.sin(2 * np.pi * 1.3 * t) * np.exp(-t)


def test_rk4_fourth_order_against_substepped_reference():
    # Reference: the same sampled system, each step integrated with dt/64 RK4 over the
    # same held force/command, so only the kernel's integration error remains; it is a
    # sum of O(dt^5) local errors over a fixed horizon, i.e. O(dt^4) (16x per halving).
    law = ExponentialMass(final=0.5, amplitude=2.0, rate=6.0, threshold=0.01)
    errs = []
    for dt in (4e-3, 2e-3, 1e-3):
        p = AssistParams(dt=dt, v_eps=0.02)
        n = round(0.6 / dt)
        forces = smooth_force(np.arange(n + 1) * dt)
        res = simulate(p, law, ForceTrace(forces), 0.6)
        xd_ref, x_ref = reference_run(p, law, forces, n, 64)
        errs.append(max(np.max(np.abs(res.x - x_ref)), np.max(np.abs(res.xd - xd_ref))))
    ratios = [errs[0] / errs[1], errs[1] / errs[2]]
    assert errs[-1] < 1e-9
    for r in ratios:
        assert 12.0 < r < 24.0, (errs, ratios)  # measured 19.7, 17.8 (-> 16 as dt -> 0)


def test_agrees_with_solve_ivp_step_by_step():
    # solve_ivp (DOP853, rtol 1e-10, atol 1e-14) over each step with the same held
    # force and command; positions agree within 1e-9 m.
    p = AssistParams()
    law = ExponentialMass(final=0.5, amplitude=6.0, rate=6.0)
    dt, n = p.dt, 400
    forces = 1.2 * np.sin(np.pi * np.arange(n + 1) * dt / 0.4) ** 2
    res = simulate(p, law, ForceTrace(forces), n * dt)
    r = p.resistance
    y = np.zeros(4)  # xd, vd, x, v
    t_on = None
    xd_ref, x_ref = [0.0], [0.0]
    for k in range(n):
        t = k * dt
        f = forces[k]
        vc = y[1] + p.gain * (y[0] - y[2])
        if t_on is None and abs(vc) > law.threshold:
            t_on = t

        def rhs(tt, s, f=f, vc=vc, t_on=t_on):
            return [s[1], (f - r * np.tanh(s[1] / p.v_eps)) / _m1(law, tt, t_on), s[3], (vc - s[3]) / p.servo_tau]

        sol = solve_ivp(rhs, (t, t + dt), y, method="DOP853", rtol=1e-10, atol=1e-14)
        y = sol.y[:, -1]
        xd_ref.append(y[0])
        x_ref.append(y[2])
    assert_allclose(res.xd, xd_ref, rtol=0, atol=1e-9)
    assert_allclose(res.x, x_ref, rtol=0, atol=1e-9)
    assert np.max(np.abs(res.x)) > 0.005  # the run actually moves (5.6 mm)


def test_constant_force_gives_constant_acceleration_and_servo_lag():
    # Analytic: once vd >> v_eps, tanh = 1 and dvd/dt = (F - mu m2 g)/m1 exactly for RK4;
    # the sampled servo loop then lags xd by A*(tau + dt/2)/G: the continuous loop's
    # A*tau/G plus the half-sample delay of the held command (checked to 1e-4 relative).
    p = AssistParams()
    m1, F = 0.5, 1.0
    res = simulate(p, ConstantMass(m1), ForceTrace(np.full(600, F)), 0.55)
    A = (F - p.resistance) / m1
    late = res.vd > 0.05
    dv = np.diff(res.vd)[late[:-1]]
    assert_allclose(dv, A * p.dt, rtol=1e-9)
    lag = res.xd - res.x
    assert_allclose(lag[-50:], A * (p.servo_tau + p.dt / 2) / p.gain, rtol=1e-4)
    assert res.fault is None


def test_zero_force_from_rest_stays_at_rest_exactly():
    res = simulate(AssistParams(), ConstantMass(0.5), ForceTrace(np.zeros(10)), 1.0)
    for name in ("force", "xd", "vd", "x", "v", "vc", "a"):
        assert_array_equal(getattr(res, name), 0.0)
    assert len(res.t) == 1001
