"""From Run to the first sample: a paced trial in a cold spawned process beside a warm standby.

What the server does when *Run* is pressed on a paced rig (``sim-paced``): hand the trial to
a process of its own and wait for its first chunk of samples (100 samples, 0.1 s of trial
time: the first thing the live trace can draw). Cold: the process is spawned at Run and
imports numpy and loads the kernel first. Warm: a `StandbyTrialProcess` started (and warmed)
before Run. Target: the first sample within 0.5 s of Run, warm. Both in the same run, so
they share the machine's load. Environment knob: BENCH_RIG_START_REPEATS (default 5).
"""

from __future__ import annotations

import os
import time

import numpy as np

from sim_backend import AssistParams, Box, ConstantMass
from sim_backend.trial_runner import StandbyTrialProcess, run_trial

TARGET_S = 0.5
SPEC = {"kind": "sim", "subject_seed": 3, "box": Box("medium", 12.0, 6.0, 5.0)}
DURATION_S = 0.5


def first_sample_s(standby: StandbyTrialProcess | None) -> float:
    """Seconds from the call to the first chunk of samples reaching this process."""
    t0 = time.perf_counter()
    first: list[float] = []

    def on_samples(_chunk) -> None:
        if not first:
            first.append(time.perf_counter() - t0)

    run_trial(
        SPEC,
        AssistParams(),
        ConstantMass(0.5),
        DURATION_S,
        paced=True,
        in_process=False,
        on_samples=on_samples,
        chunk_size=100,
        standby=standby,
        max_consecutive_misses=1000,
    )
    return first[0]


def warm_standby(timeout_s: float = 120.0) -> StandbyTrialProcess:
    proc = StandbyTrialProcess().start()
    deadline = time.monotonic() + timeout_s
    while not proc.ready:
        if time.monotonic() > deadline:
            raise RuntimeError("the standby process did not warm up")
        time.sleep(0.05)
    return proc


def main() -> None:
    repeats = int(os.environ.get("BENCH_RIG_START_REPEATS", "5"))
    cold, warm = [], []
    for _ in range(repeats):  # interleaved, so both see the same load
        cold.append(first_sample_s(None))
        warm.append(first_sample_s(warm_standby()))
    load = os.getloadavg()[0]
    print(f"load average (1 min) {load:.1f} on {os.cpu_count()} CPUs; {repeats} trials each; target {TARGET_S} s\n")
    print("| start | first sample p50 (s) | max (s) | within target |")
    print("|---|---|---|---|")
    for name, values in (("cold spawn at Run", cold), ("warm standby", warm)):
        v = np.array(values)
        within = int(np.count_nonzero(v <= TARGET_S))
        print(f"| {name} | {np.median(v):.3f} | {v.max():.3f} | {within}/{len(v)} |")


if __name__ == "__main__":
    main()
