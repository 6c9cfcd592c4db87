"""Benchmark of the stimulus-fidelity check: one 5 s trial at 1 kHz, beside simulating it."""

from __future__ import annotations

import os
import statistics
import time

from sim_backend import AssistParams, ConstantMass, ExponentialMass, VirtualSubject, estimate_fidelity, simulate

DURATION = 5.0
REPEATS = 200


def _medians_s(fn, repeats: int = REPEATS) -> tuple[float, float]:
    """Median CPU time of the calling thread and median wall time of fn(), s.

    The CPU time is the figure: on a shared machine a call of a few ms spans
    scheduler slices, and its wall time counts the other jobs' turns.
    """
    fn()  # warm (scipy.optimize is imported on the first exponential fit)
    cpu, wall = [], []
    for _ in range(repeats):
        c0, t0 = time.thread_time(), time.perf_counter()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
    return statistics.median(cpu), statistics.median(wall)


def measure() -> list[tuple[str, str, str, str, bool]]:
    """Run the benchmark.

    Returns
    -------
    list of tuple
        ``(figure, measured, baseline, target, pass)`` rows.
    """
    p, vs = AssistParams(), VirtualSubject(0, "medium")
    rows = []
    for name, law in (
        ("constant m1", ConstantMass(0.5)),
        ("exponential m1 (rate searched)", ExponentialMass(0.5, 6.0, 6.0)),
    ):
        res = simulate(p, law, vs, DURATION)
        c_fid, w_fid = _medians_s(lambda res=res, law=law: estimate_fidelity(res, p, law))
        c_sim, w_sim = _medians_s(lambda law=law: simulate(p, law, vs, DURATION))
        rows.append(
            (
                f"estimate_fidelity, one 5 s trial at 1 kHz, {name} (CPU time, median of {REPEATS})",
                f"{c_fid * 1e3:.3f} ms (wall {w_fid * 1e3:.3f} ms)",
                f"simulate the same trial: {c_sim * 1e3:.3f} ms (wall {w_sim * 1e3:.3f} ms)",
                "<= 2 ms",
                c_fid <= 2e-3,
            )
        )
    return rows


def main() -> None:
    """Print the benchmark table (markdown).

    Returns
    -------
    None
    """
    rows = measure()
    print(f"(cores: {os.cpu_count()}, load average at the end: {os.getloadavg()[0]:.2f})\n")
    print("| figure | measured | baseline (same run) | target | pass |")
    print("|---|---|---|---|---|")
    for fig, val, base, target, ok in rows:
        print(f"| {fig} | {val} | {base} | {target} | {'pass' if ok else 'FAIL'} |")


if __name__ == "__main__":
    main()
