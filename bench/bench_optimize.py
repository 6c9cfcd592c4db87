"""Benchmark of the assist optimizer: one proposal after a trial, and the full optimize-check.

Run with ``.venv/bin/python -m bench bench_optimize``. The proposal row times
``optimize_run`` after 19 counted trials of the preset ``rahman2011-optimize`` (a GP fit,
the recommendation, the surface and the next point: what the server computes when a
trial completes); the target is 200 ms. Its CPU time (``time.process_time``) is printed
beside the wall time: it moves less with the load of a shared machine. The check row
runs ``assistlab optimize-check --subjects 20 --budget 20`` (docs/optimize.md) and
prints its mean regrets.
"""

from __future__ import annotations

import time

import numpy as np

from app.optimization import run_check
from app.optimization.virtual import virtual_trial
from app.protocols import get_preset, optimize_run
from sim_backend import VirtualSubject

TARGET_PROPOSAL_S = 0.2


def _trials(protocol, n: int):
    subject = VirtualSubject(0, "medium")
    rng = np.random.default_rng(0)
    trials = []
    for _ in range(n):
        run = optimize_run(protocol, "medium", session_seed=1, trials=trials)
        trials.append(virtual_trial(subject, protocol, run.next.point, rng=rng))
    return trials


def main() -> None:
    """Print the benchmark table (markdown)."""
    protocol = get_preset("rahman2011-optimize")
    trials = _trials(protocol, 19)
    times, cpu = [], []
    for _ in range(5):
        t0, c0 = time.perf_counter(), time.process_time()
        optimize_run(protocol, "medium", session_seed=1, trials=trials)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    best = min(times)
    print("| case | wall time | CPU time | target | ok |")
    print("|---|---|---|---|---|")
    print(
        f"| one proposal after 19 trials (median of 5) | {1000 * float(np.median(times)):.0f} ms "
        f"(best {1000 * best:.0f} ms) | {1000 * float(np.median(cpu)):.0f} ms (best {1000 * min(cpu):.0f} ms) "
        f"| {1000 * TARGET_PROPOSAL_S:.0f} ms | {'yes' if best <= TARGET_PROPOSAL_S else 'NO'} |"
    )
    t0 = time.perf_counter()
    result = run_check(protocol, subjects=20, budget=20, seed=0)
    elapsed = time.perf_counter() - t0
    m = result.mean_regret
    print()
    print("| optimize-check, 20 subjects, budget 20 | optimizer | random | grid | within 10 % | target met |")
    print("|---|---|---|---|---|---|")
    print(
        f"| mean regret ({elapsed:.0f} s) | {m['optimizer']:.3f} | {m['random']:.3f} | {m['grid']:.3f} "
        f"| {result.within_10pct:.0%} | {'yes' if result.target_met else 'NO'} |"
    )
