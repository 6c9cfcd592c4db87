"""Benchmarks of sim_backend: one 5 s trial vs a plain-Python RK4 loop, and a 3,600-trial batch."""

from __future__ import annotations

import json
import math
import statistics
import subprocess
import sys
import time

import numpy as np

from sim_backend import AssistParams, ConstantMass, VirtualSubject, simulate, simulate_batch

DURATION = 5.0
BATCH_REPEATS = 5


def python_baseline(params: AssistParams, m1: float, sp: np.ndarray, duration: float) -> list[float]:
    """The same sampled model (docs/model.md) as a plain-Python RK4 loop under a constant m1,
    with the same virtual operator (sim_backend.operator_model); the baseline the compiled
    kernel is measured against."""
    dt, G, tau, ve = params.dt, params.gain, params.servo_tau, params.v_eps
    r = params.mu * params.m2 * params.g
    onset, inv_t, D, K, B, hold, ramp, m_exp, gam, p_tau, r_ff, inv_vff = (float(v) for v in sp)
    alpha = -math.expm1(-dt / p_tau)
    n = round(duration / dt)
    xd = vd = x = v = 0.0
    s, p, trel = 0.0, -1.0, math.inf
    xs = []
    for k in range(n + 1):
        t = k * dt
        if t >= onset:
            p = m1 if p < 0 else p + alpha * (m1 - p)
        om = ((m_exp / p) ** gam if p > m_exp else 1.0) * inv_t
        xp = D * s**3 * (10 - 15 * s + 6 * s * s)
        vp = D * om * s * s * (30 - 60 * s + 30 * s * s)
        ap = D * om * om * s * (60 - 180 * s + 120 * s * s)
        f = max(p, 0.0) * ap + r_ff * min(1.0, vp * inv_vff) + K * (xp - x) + B * (vp - v)
        if t >= trel:
            f = f * 0.5 * (1 + math.cos(math.pi * (t - trel) / ramp)) if t < trel + ramp else 0.0
        if t >= onset and s < 1.0:
            s += om * dt
            if s >= 1.0:
                s, trel = 1.0, t + hold
        vc = vd + G * (xd - x)
        xs.append(x)
        if k == n:
            break
        k1v = (f - r * math.tanh(vd / ve)) / m1
        k2v = (f - r * math.tanh((vd + dt * k1v / 2) / ve)) / m1
        k3v = (f - r * math.tanh((vd + dt * k2v / 2) / ve)) / m1
        k4v = (f - r * math.tanh((vd + dt * k3v) / ve)) / m1
        xd += dt * (vd + 2 * (vd + dt * k1v / 2) + 2 * (vd + dt * k2v / 2) + (vd + dt * k3v)) / 6
        vd += dt * (k1v + 2 * k2v + 2 * k3v + k4v) / 6
        s1 = (vc - v) / tau
        s2 = (vc - (v + dt * s1 / 2)) / tau
        s3 = (vc - (v + dt * s2 / 2)) / tau
        s4 = (vc - (v + dt * s3)) / tau
        x += dt * (v + 2 * (v + dt * s1 / 2) + 2 * (v + dt * s2 / 2) + (v + dt * s3)) / 6
        v += dt * (s1 + 2 * s2 + 2 * s3 + s4) / 6
        # same flush rule as the kernel (states below 1e-200 -> 0.0)
        xd, vd, x, v = (0.0 if abs(q) < 1e-200 else q for q in (xd, vd, x, v))
    return xs


def conditions(n_subjects: int = 100):
    """Experiment 1's 36 conditions for n virtual subjects (params, laws, sources lists)."""
    params = {m2: AssistParams(m2=m2) for m2 in (0.03, 0.06, 0.09)}
    laws = {m1: ConstantMass(m1) for m1 in (0.5, 1.0, 1.5, 2.0)}
    ps, ls, ss = [], [], []
    for seed in range(n_subjects):
        for box in ("large", "medium", "small"):
            vs = VirtualSubject(seed, box)
            for m1 in laws:
                for m2 in params:
                    ps.append(params[m2])
                    ls.append(laws[m1])
                    ss.append(vs)
    return ps, ls, ss


def _peak_rss_mb() -> float:
    # VmHWM, the high-water mark of this process's own memory. Not ru_maxrss: Linux keeps
    # that across fork + exec, so a child started by a big parent (the `make bench`
    # process, after the other benchmarks) reports at least the parent's RSS.
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _batch_memory_child() -> None:
    import tracemalloc

    ps, ls, ss = conditions()
    simulate_batch(ps[:36], ls[:36], ss[:36], DURATION)  # compiled/cached before measuring
    tracemalloc.start()
    b = simulate_batch(ps, ls, ss, DURATION)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss_mb = _peak_rss_mb()
    print(json.dumps({"tracemalloc_mb": peak / 2**20, "maxrss_mb": rss_mb, "rows": len(b)}))


def measure() -> list[tuple[str, str, str, str, bool]]:
    """Run the benchmarks.

    Returns
    -------
    list of tuple
        ``(figure, measured, baseline, target, pass)`` rows.
    """
    p, law, vs = AssistParams(), ConstantMass(0.5), VirtualSubject(0, "medium")
    simulate(p, law, vs, DURATION)  # JIT / cache load
    times = []
    for _ in range(300):
        t0 = time.perf_counter()
        simulate(p, law, vs, DURATION)
        times.append(time.perf_counter() - t0)
    t_sim = statistics.median(times)
    base = []
    for _ in range(5):
        t0 = time.perf_counter()
        xs = python_baseline(p, 0.5, vs.vector(), DURATION)
        base.append(time.perf_counter() - t0)
    t_base = statistics.median(base)
    err = float(np.max(np.abs(np.asarray(xs) - simulate(p, law, vs, DURATION).x)))
    speedup = t_base / t_sim

    import numba

    threads = numba.get_num_threads()
    ps, ls, ss = conditions()
    simulate_batch(ps[:36], ls[:36], ss[:36], DURATION, parallel=False)  # compiled/cached
    simulate_batch(ps[:36], ls[:36], ss[:36], DURATION)
    # This VM's speed drifts by up to ~60 % within minutes (other tenants on the host):
    # each configuration runs BATCH_REPEATS times, interleaved, and the table gives the
    # best run (as timeit does: interference only ever slows a run down) and the median.
    # The CPU time (process_time: all threads) is given beside the wall clock: it does not
    # count the time other jobs hold the cores.
    t_ser, c_ser, t_pars, c_pars = [], [], [], []
    for _ in range(BATCH_REPEATS):
        c0 = time.process_time()
        t0 = time.perf_counter()
        b = simulate_batch(ps, ls, ss, DURATION, parallel=False)
        t_ser.append(time.perf_counter() - t0)
        c_ser.append(time.process_time() - c0)
        c0 = time.process_time()
        t0 = time.perf_counter()
        bp = simulate_batch(ps, ls, ss, DURATION)  # the default: parallel=True, all threads
        t_pars.append(time.perf_counter() - t0)
        c_pars.append(time.process_time() - c0)
    t_batch, c_batch, t_par, c_par = min(t_ser), min(c_ser), min(t_pars), min(c_pars)
    rate = len(b) / t_batch
    rate_med = len(b) / statistics.median(t_ser)
    faults = int(b.faulted.sum())
    rate_par = len(bp) / t_par
    rate_par_med = len(bp) / statistics.median(t_pars)
    same = all(np.array_equal(bp.metrics[name], b.metrics[name], equal_nan=True) for name in b.metrics.dtype.names)

    # Twice: the first child may compile kernels into numba's cache (LLVM's memory counts in
    # its max RSS); the second measures what a batch costs with the cache warm.
    for _ in range(2):
        child = subprocess.run(
            [sys.executable, "-c", "from bench.bench_sim import _batch_memory_child as c; c()"],
            capture_output=True,
            text=True,
            check=True,
        )
    mem = json.loads(child.stdout.strip().splitlines()[-1])
    return [
        ("simulate, one 5 s trial at 1 kHz (median of 300)", f"{t_sim * 1e3:.3f} ms", "—", "<= 1 ms", t_sim <= 1e-3),
        (
            "speed-up vs plain-Python RK4 loop (same model)",
            f"{speedup:.0f}x",
            f"{t_base * 1e3:.1f} ms/trial (max |dx| {err:.1e} m)",
            ">= 25x",
            speedup >= 25 and err < 1e-12,
        ),
        (
            f"simulate_batch, 3,600 trials (100 subjects x 36 conditions), default (parallel, {threads} threads)",
            f"{rate_par:,.0f} trials/s best of {BATCH_REPEATS} ({t_par:.2f} s; median {rate_par_med:,.0f}/s; "
            f"{len(bp) / c_par:,.0f} trials per CPU-second; {faults} faults, identical metrics to serial: {same})",
            f"{rate:,.0f} trials/s best, {rate_med:,.0f} median (parallel=False); {1 / t_base:,.0f} trials/s (Python)",
            ">= 8,000 trials/s",
            rate_par >= 8000 and same,
        ),
        (
            "simulate_batch, same, parallel=False (one thread)",
            f"{rate:,.0f} trials/s best of {BATCH_REPEATS} ({t_batch:.2f} s; median {rate_med:,.0f}/s; "
            f"{len(b) / c_batch:,.0f} trials per CPU-second)",
            f"{1 / t_base:,.0f} trials/s (Python)",
            "— (the target is for the default)",
            True,
        ),
        (
            "batch peak memory, metrics only (subprocess)",
            f"{mem['maxrss_mb']:.0f} MB peak RSS (VmHWM)",
            f"{mem['tracemalloc_mb']:.2f} MB tracemalloc peak in the call",
            "<= 300 MB",
            mem["maxrss_mb"] <= 300,
        ),
    ]


def main() -> None:
    """Print the benchmark table (markdown).

    Returns
    -------
    None
    """
    import os

    rows = measure()
    print(f"(cores: {os.cpu_count()}, load average at the end: {os.getloadavg()[0]:.2f})\n")
    print("| figure | measured | baseline (same run) | target | pass |")
    print("|---|---|---|---|---|")
    for fig, val, base, target, ok in rows:
        print(f"| {fig} | {val} | {base} | {target} | {'pass' if ok else 'FAIL'} |")


if __name__ == "__main__":
    main()
