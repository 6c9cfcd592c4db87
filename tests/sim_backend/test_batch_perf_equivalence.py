"""The fast batch paths (lanes, threads, on-the-fly metrics, exact shortcuts) give exactly
the numbers of single runs."""

import math

import numpy as np
import pytest
from numba import njit
from numpy.testing import assert_array_equal

from sim_backend import (
    AssistParams,
    ConstantMass,
    ExponentialMass,
    ForceTrace,
    VirtualSubject,
    kernel,
    simulate,
    simulate_batch,
    trial_metrics,
)

P = AssistParams()


def _mixed_trials():
    ps, ls, ss, ds = [], [], [], []
    # Experiment 1 style conditions (3 subjects x 3 boxes x m1 x m2), plus odd ones
    for seed in range(3):
        for box in ("large", "medium", "small"):
            vs = VirtualSubject(seed, box)
            for m1 in (0.5, 2.0):
                for m2 in (0.03, 0.09):
                    ps.append(AssistParams(m2=m2))
                    ls.append(ConstantMass(m1))
                    ss.append(vs)
                    ds.append(5.0)
    odd = [
        (P, ExponentialMass(0.5, 6.0, 6.0), VirtualSubject(3, "large"), 5.0),
        (AssistParams(m2=0.09), ExponentialMass(1.0, 6.0, 6.0), VirtualSubject(5, "small"), 4.0),
        (P, ConstantMass(0.5), ForceTrace(np.ones(300)), 3.0),  # trace shorter than the run
        (P, ConstantMass(1.0), ForceTrace(np.r_[np.zeros(100), 0.5 * np.ones(200), -np.ones(100)]), 5.0),
        (P, ConstantMass(1.0), ForceTrace(np.zeros(10)), 1.0),  # never moves: onset NaN
        (AssistParams(stroke=0.05), ConstantMass(0.5), VirtualSubject(1), 5.0),  # stroke fault
        (AssistParams(gain=1950.0), ConstantMass(0.5), ForceTrace(np.ones(300)), 2.0),
        (AssistParams(gain=2100.0), ConstantMass(0.5), ForceTrace(np.ones(50)), 1.0),  # unstable
        (P, ConstantMass(0.5), VirtualSubject(2), 0.0),  # one sample
        (P, ConstantMass(0.5), VirtualSubject(2), 0.7),  # ends during the reach
    ]
    for p, law, src, d in odd:
        ps.append(p)
        ls.append(law)
        ss.append(src)
        ds.append(d)
    return ps, ls, ss, ds


@pytest.mark.parametrize("parallel", [False, True])
def test_batch_metrics_are_exactly_those_of_single_runs(parallel):
    ps, ls, ss, ds = _mixed_trials()
    b = simulate_batch(ps, ls, ss, ds, parallel=parallel)
    for i in range(len(ps)):
        res = simulate(ps[i], ls[i], ss[i], ds[i])
        m = trial_metrics(res).as_dict()
        for key in kernel.METRIC_FIELDS:
            got, val = b.metrics[key][i], m[key]
            assert got == val or (np.isnan(got) and np.isnan(val)), (i, key, got, val)
        code = b.metrics["fault_code"][i]
        if res.fault is None:
            assert code == 0 and b.faults[i] is None
        else:
            assert code != 0 and b.faults[i] == res.fault
        ton = b.metrics["t_on"][i]
        assert (np.isnan(ton) and res.t_on is None) or ton == res.t_on


def test_default_parallel_equals_serial_and_signals_path():
    ps, ls, ss, ds = _mixed_trials()
    b_def = simulate_batch(ps, ls, ss, ds)
    b_ser = simulate_batch(ps, ls, ss, ds, parallel=False)
    b_sig = simulate_batch(ps, ls, ss, ds, return_signals=True)
    for name in b_def.metrics.dtype.names:
        assert_array_equal(b_def.metrics[name], b_ser.metrics[name])
        assert_array_equal(b_sig.metrics[name], b_ser.metrics[name])


def test_batch_of_fewer_trials_than_lanes_or_threads():
    b = simulate_batch(P, ConstantMass(0.5), VirtualSubject(0), 5.0)
    m = trial_metrics(simulate(P, ConstantMass(0.5), VirtualSubject(0), 5.0)).as_dict()
    assert len(b) == 1
    for key in kernel.METRIC_FIELDS:
        val = m[key]
        assert b.metrics[key][0] == val or (np.isnan(val) and np.isnan(b.metrics[key][0]))


# not cached: these inline the kernel's functions, and numba's cache would not see an
# edit of kernel.py
@njit
def _rational_branch(z):
    # the |z| < 0.625 branch of kernel._tanh, without the tiny-argument shortcut
    t = kernel._tanh_small(abs(z))
    return t if z >= 0.0 else -t


@njit
def _kernel_tanh_many(z, out):
    for i in range(z.shape[0]):
        out[i] = kernel._tanh(z[i])
    return out


@njit
def _vector_tanh_many(z, out):
    # the batch's branch-free tanh, in a loop LLVM vectorises as it does the batch's
    for i in range(z.shape[0]):
        out[i] = kernel._tanh_vec(z[i])
    return out


def test_tiny_tanh_shortcut_is_exact():
    # below 2**-55 kernel._tanh returns |z| (sign restored) without the rational
    # function; that must be the number the rational branch gives
    rng = np.random.default_rng(1)
    z = np.concatenate(
        [
            10.0 ** rng.uniform(-200, math.log10(2.0**-55), 20000),
            2.0**-55 * (1.0 - rng.uniform(0.0, 1e-3, 2000)),
            [2.0**-55 * (1.0 - 2.0**-52), 1e-200, 1e-197, 0.0],
        ]
    )
    z = np.concatenate([z, -z])
    got = _kernel_tanh_many(z, np.empty_like(z))
    for v, t in zip(z, got):
        assert t == _rational_branch(v) == v


def test_kernel_tanh_is_within_3_ulp_of_numpy():
    # the libm-free tanh of the friction term (rational below 0.625, Cephes' exp above,
    # exactly +-1 from 22 on): odd, and within 3 ulp of numpy's tanh everywhere
    rng = np.random.default_rng(2)
    z = np.concatenate(
        [
            np.linspace(-30.0, 30.0, 400_001),
            10.0 ** rng.uniform(-300, 1.5, 200_000),
            np.nextafter(np.array([0.625, 22.0, 2.0**-55]), 0.0),
            np.array([0.625, 22.0, 2.0**-55, 1e-310, 700.0, np.inf]),
        ]
    )
    z = np.concatenate([z, -z])
    got = _kernel_tanh_many(z, np.empty_like(z))
    ref = np.tanh(z)
    ulps = np.abs(got - ref) / np.spacing(np.abs(ref))
    assert ulps.max() <= 3.0, (ulps.max(), z[ulps.argmax()])
    assert np.all(got[np.abs(z) >= 22.0] == np.sign(z[np.abs(z) >= 22.0]))
    assert np.array_equal(got[: z.size // 2], -got[z.size // 2 :])


def test_the_batchs_branch_free_tanh_is_the_step_tanh_bit_for_bit():
    # every band (saturated, exp, rational, tiny), their edges, both signs, non-finite
    rng = np.random.default_rng(3)
    edges = np.array([22.0, 0.625, 2.0**-55, 1e-200, 1e-300, 0.0])
    z = np.concatenate(
        [
            np.linspace(-30.0, 30.0, 200_001),
            10.0 ** rng.uniform(-320, 3, 200_000),
            edges,
            np.nextafter(edges, 0.0),
            np.nextafter(edges, np.inf),
            np.array([np.inf, 700.0, 1e300]),
        ]
    )
    z = np.concatenate([z, -z])
    scalar = _kernel_tanh_many(z, np.empty_like(z))
    vector = _vector_tanh_many(z, np.empty_like(z))
    assert np.array_equal(scalar, vector)
    assert np.array_equal(np.signbit(scalar), np.signbit(vector))
    nan = _vector_tanh_many(np.array([np.nan] * 8), np.empty(8))
    assert np.isnan(nan).all()


def test_controller_shortcut_at_zero_velocity_and_force_matches_full_step():
    # vd = 0 and f = 0: the RK4 is skipped; the public per-step function gives the same
    # numbers as the full stage arithmetic would (xd unchanged, vd 0), for both laws
    for law in (ConstantMass(0.7), ExponentialMass(0.5, 6.0, 6.0)):
        lv = law.vector()
        for trig in (False, True):
            vc, m1, xd1, vd1, tr, ton = kernel.controller_sample(
                P.vector(), lv, 1234, 0.0, 0.0123, 0.0, 0.0121, trig, 0.4
            )
            assert xd1 == 0.0123 and vd1 == 0.0
            assert vc == 0.0 + P.gain * (0.0123 - 0.0121)
