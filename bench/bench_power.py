"""Benchmark of the power analysis: 1,000 studies × 10 subjects × 36 trials, and 2 Dask workers vs 1.

Run with ``.venv/bin/python -m bench bench_power``. The studies are Experiment 1's (36
conditions, 22 tests: 21 repeated-measures ANOVA effects and the perceived weight's size
ANOVA) on fresh virtual cohorts of 10. Each figure is printed beside its baseline,
measured in the same run: the 1,000 studies beside the bare ``simulate_batch`` of their
trials (on a tenth of them, scaled), two worker processes beside one. The machine's
load average is printed with them: on a shared machine the figures move with it.
"""

from __future__ import annotations

import os
import time

from distributed import Client, LocalCluster

from app.power.cluster import run_power
from app.power.engine import ProtocolSimulator
from app.protocols import get_preset
from sim_backend import AssistParams, VirtualSubject
from sim_backend.batch import simulate_batch

STUDIES, SUBJECTS = 1000, 10
SCALING_STUDIES = 200
TARGET_S = 120.0
TARGET_SCALING = 1.7


def _cluster_run(simulator, workers: int, studies: int) -> tuple[float, float]:
    """(cluster start-up s, studies s) on an embedded cluster of ``workers`` processes."""
    t0 = time.perf_counter()
    with (
        LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None) as cluster,
        Client(cluster) as client,
    ):
        # the workers import the engine and load the kernels before the clock starts
        run_power(simulator, sizes=[SUBJECTS], studies=workers * 10, seed=99, alpha=0.05, client=client)
        t1 = time.perf_counter()
        run_power(simulator, sizes=[SUBJECTS], studies=studies, seed=1, alpha=0.05, client=client)
        t2 = time.perf_counter()
    return t1 - t0, t2 - t1


def _batch_floor(simulator) -> float:
    """Seconds for the studies' trials through ``simulate_batch`` alone (a tenth of them, scaled)."""
    cells = simulator.cells
    subjects = [VirtualSubject(s, c.box) for s in range(SUBJECTS) for c in cells]
    params = [AssistParams(m2=c.m2) for c in cells] * SUBJECTS
    laws = [c.law for c in cells] * SUBJECTS
    simulate_batch(params[:2], laws[:2], subjects[:2])
    t0 = time.perf_counter()
    for _ in range(STUDIES // 10):
        simulate_batch(params, laws, subjects, duration=simulator.duration)
    return (time.perf_counter() - t0) * 10


def main() -> None:
    simulator = ProtocolSimulator(get_preset("rahman2011-exp1"))
    trials = STUDIES * SUBJECTS * len(simulator.cells)
    load_before = os.getloadavg()[0]
    workers = os.cpu_count() or 1
    floor = _batch_floor(simulator)
    start, total = _cluster_run(simulator, workers, STUDIES)
    _, one = _cluster_run(simulator, 1, SCALING_STUDIES)
    _, two = _cluster_run(simulator, 2, SCALING_STUDIES)
    load_after = os.getloadavg()[0]
    scaling = one / two
    print("| figure | measured | baseline (same run) | target |")
    print("|---|---|---|---|")
    print(
        f"| power, {STUDIES:,} studies × {SUBJECTS} subjects × {len(simulator.cells)} trials "
        f"({trials:,} trials, {len(simulator.tests)} tests each), {workers} workers | {total:.1f} s "
        f"(+ {start:.1f} s cluster start) | `simulate_batch` of the same trials alone {floor:.1f} s "
        f"| ≤ {TARGET_S:.0f} s ({'met' if total <= TARGET_S else 'NOT met'}) |"
    )
    print(
        f"| 2 worker processes vs 1, {SCALING_STUDIES} studies | {two:.1f} s, {scaling:.2f}× | 1 worker {one:.1f} s "
        f"| ≥ {TARGET_SCALING}× ({'met' if scaling >= TARGET_SCALING else 'NOT met'}) |"
    )
    print(f"| load average (1 min) before / after | {load_before:.1f} / {load_after:.1f} | {workers} cores | — |")


if __name__ == "__main__":
    main()
