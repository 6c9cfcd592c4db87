"""Real-time loop lateness: RealtimeLoop on SimulatedRig (10 s paced) beside naive loops.

Lateness of step k = when the step began − its tick t0 + k·dt. Targets: p99 ≤ 200 µs, no
step later than 1 ms. The baselines run the same controller and simulated servo.
Environment knobs: BENCH_RT_SECONDS (default 10), BENCH_BASELINE_SECONDS (default 3).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np

from sim_backend import AssistParams, ConstantMass, VirtualSubject
from sim_backend.controller import Controller
from sim_backend.simulated_rig import SimulatedRig
from sim_backend.trial_runner import run_trial

PARAMS = AssistParams()
LAW = ConstantMass(0.5)


def _rig() -> SimulatedRig:
    # a virtual subject's reach and release: the controller does real work every step
    return SimulatedRig(VirtualSubject(3, box="medium"), PARAMS)


def _row(name: str, late_us: np.ndarray, wall: float, cpu: float, misses: int | str) -> dict:
    return {
        "loop": name,
        "seconds": round(wall, 2),
        "p50": float(np.percentile(late_us, 50)),
        "p99": float(np.percentile(late_us, 99)),
        "max": float(late_us.max()),
        "over_1ms": int(np.count_nonzero(late_us > 1000.0)),
        "misses": misses,
        "cpu": cpu / wall,
    }


def _naive(seconds: float, until_tick: bool) -> dict:
    """sleep(0.001) after each step, or sleep until the next tick (no spin)."""
    rig = _rig()
    ctrl = Controller(PARAMS, LAW)
    n = int(seconds * 1000)
    late = np.zeros(n + 1)
    rig.start_trial()
    pc = time.perf_counter_ns
    t0 = pc() + 1_000_000
    c0, w0 = time.process_time(), time.perf_counter()
    for k in range(n + 1):
        tick = t0 + k * 1_000_000
        if until_tick:
            wait = tick - pc()
            if wait > 0:
                time.sleep(wait / 1e9)
        elif k:
            time.sleep(0.001)
        late[k] = (pc() - tick) / 1e3
        f, x = rig.read()
        rig.write(ctrl.step(k, f, x))
    wall = time.perf_counter() - w0
    name = "sleep until tick, no spin" if until_tick else "naive time.sleep(0.001)"
    return _row(name, np.maximum(late, 0.0), wall, time.process_time() - c0, "—")


def _loop(seconds: float, realtime_priority: bool) -> dict:
    rig = _rig()
    c0, w0 = time.process_time(), time.perf_counter()
    rec = run_trial(
        rig, PARAMS, LAW, seconds, paced=True, max_consecutive_misses=1_000_000, realtime_priority=realtime_priority
    )
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    t = rec.timing
    name = "RealtimeLoop, SCHED_FIFO" if t.realtime_priority else "RealtimeLoop (sleep + 300 µs spin)"
    if realtime_priority and not t.realtime_priority:
        name += " [FIFO refused]"
    return {
        "loop": name,
        "seconds": round(t.wall_s, 2),
        "p50": t.lateness_us_p50,
        "p99": t.lateness_us_p99,
        "max": t.lateness_us_max,
        "over_1ms": t.steps_late_over_1ms,
        "misses": t.misses,
        "cpu": cpu / wall,
    }


def _udp(seconds: float) -> tuple[dict, dict]:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sim_backend.rig_emulator",
            "--port",
            "0",
            "--realtime-priority",
            "--exit-after",
            str(seconds + 30),
        ],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        port = int(proc.stdout.readline().rsplit(":", 1)[1])
        spec = {"kind": "udp", "host": "127.0.0.1", "port": port, "read_timeout_s": 0.0008, "lost_after_s": 1.0}
        c0, w0 = time.process_time(), time.perf_counter()
        rec = run_trial(
            spec, PARAMS, LAW, seconds, paced=True, max_consecutive_misses=1_000_000, realtime_priority=True
        )
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    finally:
        proc.terminate()
        proc.communicate(timeout=10)
    t = rec.timing
    row = {
        "loop": "RealtimeLoop over UDP to rig_emulator" + (", FIFO" if t.realtime_priority else ""),
        "seconds": round(t.wall_s, 2),
        "p50": t.lateness_us_p50,
        "p99": t.lateness_us_p99,
        "max": t.lateness_us_max,
        "over_1ms": t.steps_late_over_1ms,
        "misses": t.misses,
        "cpu": cpu / wall,
    }
    return row, rec.link


def main() -> None:
    """Print the lateness table (markdown)."""
    rt_s = float(os.environ.get("BENCH_RT_SECONDS", "10"))
    base_s = float(os.environ.get("BENCH_BASELINE_SECONDS", "3"))
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    rows = [
        _naive(base_s, until_tick=False),
        _naive(base_s, until_tick=True),
        _loop(rt_s, realtime_priority=False),
        _loop(rt_s, realtime_priority=True),
    ]
    udp_row, link = _udp(min(rt_s, 5.0))
    rows.append(udp_row)
    print(
        f"{os.cpu_count()} CPUs, load average {load:.2f} at start; lateness in µs "
        "(step start − its tick); target p99 ≤ 200 µs, max ≤ 1000 µs\n"
    )
    print("| loop | s | p50 | p99 | max | steps > 1 ms late | deadline misses | CPU (1 core) |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['loop']} | {r['seconds']} | {r['p50']:.1f} | {r['p99']:.1f} | {r['max']:.1f} "
            f"| {r['over_1ms']} | {r['misses']} | {100 * r['cpu']:.0f} % |"
        )
    keys = (
        "sent",
        "received",
        "dropped",
        "late",
        "duplicated",
        "out_of_order",
        "timeouts",
        "rtt_us_p50",
        "rtt_us_p99",
        "rtt_us_max",
    )
    print("\nUDP link:", json.dumps({k: (round(link[k], 1) if isinstance(link[k], float) else link[k]) for k in keys}))
    fifo = rows[3]
    ok = fifo["p99"] <= 200.0 and fifo["max"] <= 1000.0
    print(f"\ntarget (RealtimeLoop, SCHED_FIFO): {'met' if ok else 'NOT met'}")


if __name__ == "__main__":
    main()
