"""Compile the simulation's numba kernels once, before pytest's workers start.

numba caches the compiled kernels beside ``sim_backend/kernel.py``. On a new checkout, or
after ``kernel.py`` changes, that cache is empty and every worker would compile the same
kernels at once (about 60 CPU-seconds each), in its first test that runs a trial: on a
loaded machine that trial outlasts its planned end and the grace period, the runner
faults it as lost, and the test fails. With the cache warm this takes under two
CPU-seconds. Run as ``python -m tests.support.warm_kernels``.
"""

from __future__ import annotations

from sim_backend import (
    AssistParams,
    ConstantMass,
    Controller,
    ForceTrace,
    SimulatedRig,
    simulate,
    simulate_batch,
    trial_metrics,
)
from sim_backend.subjects import VirtualSubject


def main() -> None:
    # numba compiles one version per signature: the arrays' read-only flags count, so the
    # runs below reach each packing of a source that the package makes.
    params, law = AssistParams(), ConstantMass(0.5)
    subjects = [VirtualSubject(0), VirtualSubject(1)]
    trial_metrics(simulate(params, law, subjects[0], 1.0))  # a virtual subject, and the metrics
    simulate(params, law, ForceTrace([0.0] * 100), 0.1)  # a recorded force trace
    simulate_batch(params, law, subjects, 1.0)  # the batch, threaded
    simulate_batch(params, law, subjects, 1.0, return_signals=True)  # and with its signals
    Controller(params, law).step(0, 0.0, 0.0)  # the per-sample steps of the real-time loop
    SimulatedRig(subjects[0], params, law)


if __name__ == "__main__":
    main()
