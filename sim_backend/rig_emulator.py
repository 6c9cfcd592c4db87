"""Plays the rig PC's DAQ bridge over UDP on loopback: a simulated servo and subject.

Each COMMAND is answered with the next SAMPLE in raw units (volts, counts) through the
inverse of the rig profile's calibration, so a host drives it exactly as it would the
real bridge. Faults can be injected (dropped, duplicated, delayed datagrams, a stall, a
servo alarm) to test the host's accounting, and rendering faults (a transport delay in
front of the servo, a mis-scaled force sensor) to test the stimulus-fidelity check.
A COMMAND(REFERENCE) carries the mass of a reference weight the host says is on the
sensor (in a lab it is physically there): the emulator's sensor then reads
``force_scale · m · g`` (plus its offset and noise), for the force calibration.

    python -m sim_backend.rig_emulator --port 5005 [--subject-seed 3] [--box medium] [--law JSON]
        [--drop-every K] [--duplicate-every K] [--delay-every K --delay-ms D]
        [--latency-ms L] [--force-scale S] [--stall-after S] [--fault-after S] [--exit-after S]

It prints ``listening on HOST:PORT`` once bound (``--port 0`` picks a free port) and,
on exit (SIGINT/SIGTERM or ``--exit-after``), a JSON line of its counters.
"""

from __future__ import annotations

import argparse
import heapq
import ipaddress
import json
import os
import select
import signal
import socket
import sys
import threading
import time
from collections import deque
from typing import Any

import numpy as np

from .force_calibration import STANDARD_GRAVITY
from .params import AssistParams, law_from_dict
from .rig_calibration import Calibration, RigProfile
from .simulated_rig import SimulatedRig
from .wire import (
    CMD_REFERENCE,
    CMD_START,
    CMD_STOP,
    CMD_TARE,
    ST_CLAMPED,
    ST_CMD_GAP,
    ST_REFERENCE,
    ST_RUNNING,
    ST_SERVO_FAULT,
    ST_TARE,
    Sample,
    pack_sample,
    seq_diff,
    unpack_command,
)

__all__ = ["RigEmulator", "main"]


def _loopback(host: str) -> str:
    try:
        ip = ipaddress.ip_address(socket.gethostbyname(host))
    except (OSError, ValueError):
        raise ValueError(f"host: cannot resolve {host!r}") from None
    if not ip.is_loopback:
        raise ValueError(f"host: the emulator binds to loopback only, got {host!r}")
    return str(ip)


class RigEmulator:
    """The hardware side of the UDP link, for tests and demos.

    Parameters
    ----------
    rig : SimulatedRig
        Servo plant and force source (SI units).
    profile : RigProfile
        The calibration the host uses; the emulator applies its inverse.
    host, port : str, int
        Loopback address to bind (port 0: a free one; see `address`).
    sensor_offset_v : float
        The force sensor's true output at zero force (the host's tare finds it).
    noise_v : float
        Standard deviation of Gaussian noise on the sensor, volts.
    origin_counts : int
        Encoder reading with the slider at zero.
    drop_every, duplicate_every, delay_every : int
        Drop / send twice / delay every K-th sample (by sample seq: seq % K == K − 1);
        0 disables.
    delay_s : float
        How late a delayed sample goes out.
    stall_after_s, fault_after_s : float or None
        Trial time (commands after START × dt) after which the emulator stops
        answering altogether, or reports a servo alarm.
    latency_s : float
        Transport delay between a command and the servo acting on it, rounded to whole
        sample periods: the servo runs on the command sent ``round(latency_s / dt)``
        steps earlier (zero before that). Each command is still answered at once.
    force_scale : float
        The force sensor's true gain over the profile's: it reports ``force_scale``
        times the force the subject exerts.
    """

    def __init__(
        self,
        rig: Any,
        profile: RigProfile | None = None,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        sensor_offset_v: float = 0.1,
        noise_v: float = 0.0,
        origin_counts: int = 123_456,
        seed: int = 0,
        drop_every: int = 0,
        duplicate_every: int = 0,
        delay_every: int = 0,
        delay_s: float = 0.003,
        stall_after_s: float | None = None,
        fault_after_s: float | None = None,
        latency_s: float = 0.0,
        force_scale: float = 1.0,
    ):
        self.rig = rig
        self.profile = profile or RigProfile()
        self.cal = Calibration(self.profile)
        self.sensor_offset_v = float(sensor_offset_v)
        self.noise_v = float(noise_v)
        self.origin_counts = int(origin_counts)
        self.rng = np.random.default_rng(seed)
        self.drop_every = int(drop_every)
        self.duplicate_every = int(duplicate_every)
        self.delay_every = int(delay_every)
        self.delay_ns = int(delay_s * 1e9)
        self.dt = rig.params.dt
        if not latency_s >= 0:
            raise ValueError("latency_s: must be >= 0")
        if not (np.isfinite(force_scale) and force_scale != 0):
            raise ValueError("force_scale: must be a finite number other than 0")
        self.latency_steps = int(round(latency_s / self.dt))
        self.force_scale = float(force_scale)
        self._in_transit: deque[float] = deque()
        self.stall_steps = None if stall_after_s is None else int(round(stall_after_s / self.dt))
        self.fault_steps = None if fault_after_s is None else int(round(fault_after_s / self.dt))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((_loopback(host), int(port)))
        self.sock.setblocking(False)
        self.running = False
        self.stalled = False
        self.steps = 0
        self.seq = 0
        self.last_cmd_seq: int | None = None
        self.cmd_gap = False
        self.last_command = None
        self._delayed: list[tuple[int, int, bytes, tuple]] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.counts = {
            "commands": 0,
            "malformed": 0,
            "samples": 0,
            "sent": 0,
            "dropped": 0,
            "duplicated": 0,
            "delayed": 0,
            "command_gaps": 0,
            "trials": 0,
            "stalled": False,
        }

    @property
    def address(self) -> tuple[str, int]:
        """The (host, port) the emulator listens on."""
        return self.sock.getsockname()

    # --- one command -> one sample -------------------------------------------
    def _sample(self, force_n: float, x_m: float, status: int, ack: int) -> bytes:
        volts = self.cal.force_raw(force_n * self.force_scale, self.sensor_offset_v)
        if self.noise_v:
            volts += float(self.rng.normal(0.0, self.noise_v))
        counts = self.cal.counts_raw(x_m, self.origin_counts)
        if self.cmd_gap:
            status |= ST_CMD_GAP
            self.cmd_gap = False
        if self.running:
            status |= ST_RUNNING
        s = Sample(self.seq, time.perf_counter_ns(), volts, counts, ack, status)
        self.seq += 1
        self.counts["samples"] += 1
        return pack_sample(s)

    def handle(self, data: bytes, peer: tuple) -> None:
        """Answer one datagram (called by `serve`).

        Parameters
        ----------
        data : bytes
            The datagram.
        peer : tuple
            Its sender's address (the answer goes there).

        Returns
        -------
        None
        """
        c = unpack_command(data)
        if c is None:
            self.counts["malformed"] += 1
            return
        self.counts["commands"] += 1
        self.last_command = c
        if self.stalled:
            return
        if self.last_cmd_seq is not None and seq_diff(c.seq, self.last_cmd_seq) > 1:
            self.cmd_gap = True
            self.counts["command_gaps"] += 1
        self.last_cmd_seq = c.seq
        status = 0
        rig = self.rig
        if c.flags & CMD_START:
            rig.start_trial()
            self.running = True
            self.steps = 0
            self._in_transit = deque([0.0] * self.latency_steps)
            self.counts["trials"] += 1
            f, x = rig.read()
        elif c.flags & CMD_STOP:
            rig.stop()
            self.running = False
            f, x = 0.0, rig.plant.x
        elif c.flags & CMD_REFERENCE and not self.running:
            # the physical world of a force calibration: the host says what it put on
            # the sensor; the sensor reads force_scale times its weight (+ offset, noise)
            f, x = max(0.0, float(c.command_volts)) * STANDARD_GRAVITY, rig.plant.x
            status |= ST_REFERENCE
        elif c.flags & CMD_TARE or not self.running:
            f, x = 0.0, rig.plant.x
            status |= ST_TARE if c.flags & CMD_TARE else 0
        else:
            if self.stall_steps is not None and self.steps >= self.stall_steps:
                self.stalled = True
                self.counts["stalled"] = True
                return
            volts = c.command_volts
            lim = self.profile.command_limit_v
            if abs(volts) > lim:
                volts = max(-lim, min(lim, volts))
                status |= ST_CLAMPED
            self._in_transit.append(self.cal.velocity_mps(volts))
            rig.write(self._in_transit.popleft())
            self.steps += 1
            f, x = rig.read()
        if self.fault_steps is not None and self.running and self.steps >= self.fault_steps:
            status |= ST_SERVO_FAULT
        seq = self.seq
        payload = self._sample(f, x, status, c.seq)
        K = self.drop_every
        if K and seq % K == K - 1:
            self.counts["dropped"] += 1
            return
        K = self.delay_every
        if K and seq % K == K - 1:
            self.counts["delayed"] += 1
            heapq.heappush(self._delayed, (time.perf_counter_ns() + self.delay_ns, seq, payload, peer))
            return
        self._send(payload, peer)
        K = self.duplicate_every
        if K and seq % K == K - 1:
            self.counts["duplicated"] += 1
            self._send(payload, peer)

    def _send(self, payload: bytes, peer: tuple) -> None:
        try:
            self.sock.sendto(payload, peer)
            self.counts["sent"] += 1
        except OSError:
            pass

    # --- serving --------------------------------------------------------------
    def serve(self, exit_after_s: float | None = None) -> dict[str, Any]:
        """Answer commands until `shutdown` (or exit_after_s); returns the counters.

        Parameters
        ----------
        exit_after_s : float, optional
            Stop after this long.

        Returns
        -------
        dict
            The counters.
        """
        end = None if exit_after_s is None else time.monotonic() + exit_after_s
        sock = self.sock
        while not self._stop.is_set():
            now = time.perf_counter_ns()
            while self._delayed and self._delayed[0][0] <= now:
                _, _, payload, peer = heapq.heappop(self._delayed)
                self._send(payload, peer)
            timeout = 0.05
            if self._delayed:
                timeout = min(timeout, max(0.0, (self._delayed[0][0] - now) / 1e9))
            if end is not None:
                left = end - time.monotonic()
                if left <= 0:
                    break
                timeout = min(timeout, left)
            r, _, _ = select.select([sock], [], [], timeout)
            if not r:
                continue
            while True:
                try:
                    data, peer = sock.recvfrom(2048)
                except (BlockingIOError, InterruptedError):
                    break
                except ConnectionResetError:
                    continue
                self.handle(data, peer)
        return dict(self.counts)

    def start(self) -> RigEmulator:
        """Serve in a daemon thread (for tests); `shutdown` stops it.

        Returns
        -------
        RigEmulator
            self.
        """
        self._thread = threading.Thread(target=self.serve, name="rig-emulator", daemon=True)
        self._thread.start()
        return self

    def shutdown(self) -> None:
        """Stop serving and close the socket.

        Returns
        -------
        None
        """
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.sock.close()

    def __enter__(self) -> RigEmulator:
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.shutdown()


def _build_rig(args: argparse.Namespace) -> Any:
    params = AssistParams(servo_tau=args.servo_tau, dt=args.dt)
    law = law_from_dict(json.loads(args.law)) if args.law else None
    if args.force_trace:
        path = args.force_trace
        samples = np.load(path) if path.endswith(".npy") else np.loadtxt(path, delimiter=",", ndmin=1)
        return SimulatedRig.from_spec({"force_trace": np.ravel(samples).tolist()}, params)
    return SimulatedRig.from_spec({"subject_seed": args.subject_seed, "box": args.box}, params, law)


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point (see the module docstring).

    Parameters
    ----------
    argv : list of str, optional
        Arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status.
    """
    ap = argparse.ArgumentParser(
        prog="python -m sim_backend.rig_emulator", description="UDP rig emulator (loopback only)."
    )
    ap.add_argument("--host", default="127.0.0.1", help="loopback address to bind")
    ap.add_argument("--port", type=int, required=True, help="UDP port (0: a free one)")
    ap.add_argument("--subject-seed", type=int, default=0)
    ap.add_argument("--box", default="medium", choices=("small", "medium", "large"))
    ap.add_argument("--force-trace", help="a .npy or one-column .csv of forces (N) per step")
    ap.add_argument(
        "--law",
        help="the mass law the virtual operator feels, as JSON (a law's to_dict(); default: the inertia it expects)",
    )
    ap.add_argument("--profile", help="rig profile as JSON text or a path to a JSON file")
    ap.add_argument("--servo-tau", type=float, default=0.01)
    ap.add_argument("--dt", type=float, default=0.001)
    ap.add_argument("--sensor-offset-v", type=float, default=0.1)
    ap.add_argument("--noise-v", type=float, default=0.0)
    ap.add_argument("--drop-every", type=int, default=0, metavar="K")
    ap.add_argument("--duplicate-every", type=int, default=0, metavar="K")
    ap.add_argument("--delay-every", type=int, default=0, metavar="K")
    ap.add_argument("--delay-ms", type=float, default=3.0)
    ap.add_argument(
        "--latency-ms",
        type=float,
        default=0.0,
        metavar="L",
        help="transport delay before the servo acts on each command, ms (whole sample periods)",
    )
    ap.add_argument(
        "--force-scale", type=float, default=1.0, metavar="S", help="the force sensor reports S times the true force"
    )
    ap.add_argument(
        "--stall-after", type=float, default=None, metavar="S", help="stop answering after S s of trial time"
    )
    ap.add_argument(
        "--fault-after", type=float, default=None, metavar="S", help="report a servo alarm after S s of trial time"
    )
    ap.add_argument("--exit-after", type=float, default=None, metavar="S", help="exit after S s of wall time")
    ap.add_argument(
        "--realtime-priority", action="store_true", help="run under SCHED_FIFO (needs CAP_SYS_NICE; skipped otherwise)"
    )
    args = ap.parse_args(argv)
    if args.realtime_priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(40))
        except (AttributeError, OSError) as exc:
            print(f"warning: no realtime priority ({exc})", file=sys.stderr)

    profile = RigProfile()
    if args.profile:
        text = args.profile
        if not text.lstrip().startswith("{"):
            with open(text, encoding="utf-8") as fh:
                text = fh.read()
        profile = RigProfile.from_dict(json.loads(text))
    try:
        emu = RigEmulator(
            _build_rig(args),
            profile,
            host=args.host,
            port=args.port,
            sensor_offset_v=args.sensor_offset_v,
            noise_v=args.noise_v,
            drop_every=args.drop_every,
            duplicate_every=args.duplicate_every,
            delay_every=args.delay_every,
            delay_s=args.delay_ms / 1e3,
            stall_after_s=args.stall_after,
            fault_after_s=args.fault_after,
            latency_s=args.latency_ms / 1e3,
            force_scale=args.force_scale,
        )
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2

    def _term(signum: int, frame: Any) -> None:
        emu._stop.set()

    signal.signal(signal.SIGTERM, _term)
    signal.signal(signal.SIGINT, _term)
    host, port = emu.address
    print(f"listening on {host}:{port}", flush=True)
    counts = emu.serve(exit_after_s=args.exit_after)
    emu.sock.close()
    print(json.dumps(counts), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
