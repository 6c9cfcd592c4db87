"""Controller + ServoPlant + a VirtualSubject's operator stepped from Python reproduce simulate()."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from sim_backend import (
    AssistParams,
    ConstantMass,
    Controller,
    ExponentialMass,
    ForceTrace,
    ServoPlant,
    VirtualSubject,
    simulate,
)


def step_in_python(params, law, force_at, n):
    # force_at(k, x, v, m1_prev): the operator feels the m1 of the previous sample
    ctrl, servo = Controller(params, law), ServoPlant(params)
    rows = []
    for k in range(n + 1):
        x, v = servo.x, servo.v
        f = force_at(k, x, v, ctrl.m1)
        xd, vd = ctrl.xd, ctrl.vd
        vc = ctrl.step(k, f, x)
        rows.append((k * params.dt, f, xd, vd, x, v, vc, ctrl.m1, (vc - v) / params.servo_tau))
        if k < n:
            servo.step(vc)
    return np.array(rows).T, ctrl


@pytest.mark.parametrize("law", [ConstantMass(1.0), ExponentialMass(0.5, 6.0, 6.0)])
def test_python_stepping_reproduces_simulate_closed_loop(law):
    p = AssistParams()
    vs = VirtualSubject(7, "large")
    res = simulate(p, law, vs, 5.0)
    op = vs.operator(p.dt)
    rows, ctrl = step_in_python(p, law, lambda k, x, v, m1: op.force(k * p.dt, x, v, m1), 5000)
    for i, name in enumerate(("t", "force", "xd", "vd", "x", "v", "vc", "m1", "a")):
        assert_allclose(rows[i], getattr(res, name), rtol=0, atol=1e-12, err_msg=name)
    assert ctrl.t_on == res.t_on


def test_python_stepping_reproduces_simulate_open_loop():
    p = AssistParams(m2=0.06)
    f = 0.8 * np.sin(np.linspace(0, 3, 1500)) ** 2
    res = simulate(p, ConstantMass(0.5), ForceTrace(f), 2.0)
    rows, _ = step_in_python(p, ConstantMass(0.5), lambda k, x, v, m1: f[k] if k < len(f) else 0.0, 2000)
    assert_allclose(rows[4], res.x, rtol=0, atol=1e-12)
    assert_allclose(rows[6], res.vc, rtol=0, atol=1e-12)


def test_reset_returns_to_rest():
    p = AssistParams()
    ctrl, servo = Controller(p, ExponentialMass(0.5, 6.0, 6.0)), ServoPlant(p)
    for k in range(200):
        servo.step(ctrl.step(k, 1.0, servo.x))
    assert ctrl.t_on is not None and servo.x > 0
    ctrl.reset()
    servo.reset()
    assert (ctrl.xd, ctrl.vd, ctrl.t_on, ctrl.m1, servo.x, servo.v) == (0.0, 0.0, None, 6.5, 0.0, 0.0)
