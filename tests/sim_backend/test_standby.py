"""A trial process started and warmed before its trial: same trial, same samples; the pool
hands one over and starts the next only when asked; an unused one ends when released."""

from __future__ import annotations

import time

import numpy as np

from sim_backend import AssistParams, ConstantMass
from sim_backend.trial_runner import StandbyPool, StandbyTrialProcess, run_trial

PARAMS = AssistParams()
LAW = ConstantMass(0.5)
SIM = {"kind": "sim", "subject_seed": 3, "box": "medium"}
LENIENT = {"max_consecutive_misses": 10_000}  # a loaded test machine: the trial, not its pacing


def wait_ready(proc: StandbyTrialProcess, timeout: float = 180.0) -> None:
    deadline = time.monotonic() + timeout
    while not proc.ready:
        assert time.monotonic() < deadline, "the standby process never warmed up"
        time.sleep(0.05)


def test_a_warm_standby_runs_the_trial_it_is_given_exactly():
    here = run_trial(SIM, PARAMS, LAW, 0.3, paced=False)
    proc = StandbyTrialProcess().start()
    wait_ready(proc)
    chunks = []
    warm = run_trial(
        SIM, PARAMS, LAW, 0.3, paced=True, in_process=False, on_samples=chunks.append, standby=proc, **LENIENT
    )
    assert warm.fault is None and len(warm.result) == len(here.result) == 301
    np.testing.assert_array_equal(warm.result.force, here.result.force)
    np.testing.assert_array_equal(np.concatenate([c.signals["force"] for c in chunks]), here.result.force)
    assert not proc._proc.is_alive()  # one trial per process


def test_the_pool_hands_over_one_and_refills_on_request():
    pool = StandbyPool()
    assert pool.take() is None
    pool.refill()
    first = pool.take()
    assert first is not None and pool.take() is None
    pool.refill()
    pool.refill()  # one waits at a time
    second = pool._next
    assert second is not None and second is not first
    pool.close()
    second._proc.join(timeout=60)
    assert not second._proc.is_alive()  # released unused
    pool.refill()
    assert pool.take() is None  # closed: nothing new starts
    first.release()
    first._proc.join(timeout=60)
    assert not first._proc.is_alive()
