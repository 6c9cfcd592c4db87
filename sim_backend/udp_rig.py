"""The host side of the UDP link to the rig PC's DAQ bridge: `UdpRig` and its link counters.

One COMMAND a step goes out, the SAMPLE that answers it comes back (`sim_backend.wire`);
`UdpRig` calibrates both ends (`sim_backend.rig_calibration`), counts what the link
lost, duplicated or reordered, and raises `RigLost` when the bridge goes silent.
"""

from __future__ import annotations

import math
import select
import socket
import struct
import sys
import time
from collections import deque
from collections.abc import Mapping
from typing import Any

import numpy as np

from .rig import RigLost, SampleTimeout
from .rig_calibration import Calibration, RigProfile
from .wire import (
    CMD_REFERENCE,
    CMD_START,
    CMD_STOP,
    CMD_TARE,
    SEQ_MOD,
    ST_CMD_GAP,
    ST_ESTOP,
    ST_SERVO_FAULT,
    VERSION,
    Command,
    Sample,
    pack_command,
    seq_diff,
    unpack_sample,
)

__all__ = ["LinkCounters", "UdpRig"]

_TIMESPEC = struct.Struct("@qq")  # struct timespec (64-bit Linux)
# Python's socket module does not export it; the value is Linux's (asm-generic/socket.h)
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform.startswith("linux") else None)


class LinkCounters:
    """Classifies received SAMPLE datagrams by their sequence numbers.

    - dropped: sequence numbers skipped and never seen (a gap filled later is moved
      from dropped to out_of_order);
    - duplicated: a sequence number seen before (within the last `window`);
    - out_of_order: older than the newest one seen, not seen before;
    - late: arrived after the host stopped waiting for it (it answers an older command
      than the one in force), counted by `UdpRig`.

    Parameters
    ----------
    window : int
        How many recent sequence numbers are remembered (for duplicates).
    """

    def __init__(self, window: int = 4096):
        self.window = window
        self.newest: int | None = None
        self._seen: set[int] = set()
        self._order: deque[int] = deque()
        self.reset_counts()

    def reset_counts(self) -> None:
        """Zero the counters (at the start of a trial); the seq history is kept.

        Returns
        -------
        None
        """
        self.received = 0
        self.dropped = 0
        self.duplicated = 0
        self.out_of_order = 0
        self.late = 0
        self.malformed = 0

    def _remember(self, seq: int) -> None:
        self._seen.add(seq)
        self._order.append(seq)
        if len(self._order) > self.window:
            self._seen.discard(self._order.popleft())

    def classify(self, seq: int) -> str:
        """Record `seq`; return "new", "duplicate" or "out_of_order".

        Parameters
        ----------
        seq : int
            The datagram's sequence number.

        Returns
        -------
        str
            ``"new"``, ``"duplicate"`` or ``"out_of_order"``.
        """
        self.received += 1
        if seq in self._seen:
            self.duplicated += 1
            return "duplicate"
        if self.newest is None:
            self.newest = seq
            self._remember(seq)
            return "new"
        d = seq_diff(seq, self.newest)
        if d > 0:
            self.dropped += d - 1
            self.newest = seq
            self._remember(seq)
            return "new"
        # older than the newest: fills a gap counted as dropped
        self.out_of_order += 1
        self.dropped = max(0, self.dropped - 1)
        self._remember(seq)
        return "out_of_order"


def _percentiles_us(ns: list[int]) -> dict[str, float]:
    if not ns:
        return {"p50": math.nan, "p99": math.nan, "max": math.nan}
    a = np.asarray(ns, dtype=float) / 1e3
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


class UdpRig:
    """A rig on the other end of a UDP link (the DAQ bridge, or `rig_emulator`).

    Parameters
    ----------
    host, port : str, int
        The bridge's address.
    profile : RigProfile
        Calibration constants.
    read_timeout_s : float
        How long `read` waits for this step's sample before raising `SampleTimeout`
        (a deadline miss; the loop holds the previous sample).
    lost_after_s : float
        No datagram at all for this long → `RigLost` (the loop faults the trial).
    local_host, local_port : str or None, int
        Where to bind the host's socket (None: loopback for a loopback bridge, else all
        interfaces; port 0: any free port).
    """

    def __init__(
        self,
        host: str,
        port: int,
        profile: RigProfile | None = None,
        *,
        read_timeout_s: float = 0.0005,
        lost_after_s: float = 0.05,
        local_host: str | None = None,
        local_port: int = 0,
    ):
        if read_timeout_s <= 0:
            raise ValueError("read_timeout_s: must be > 0")
        if lost_after_s < read_timeout_s:
            raise ValueError("lost_after_s: must be >= read_timeout_s")
        self.address = (host, int(port))
        self.profile = profile or RigProfile()
        self.read_timeout_ns = int(read_timeout_s * 1e9)
        self.lost_after_ns = int(lost_after_s * 1e9)
        self.local = (local_host, int(local_port))
        self.calibration = Calibration(self.profile)
        self.link = LinkCounters()
        self._sock: socket.socket | None = None
        self._seq = 0
        self._expect: int | None = None  # ack_seq of the sample answering the last command
        self._current: Sample | None = None
        self._last_rx_ns = 0
        self._sent_ns: dict[int, int] = {}
        self._rtt_ns: list[int] = []
        self._timeouts = 0
        self._realtime_offset_ns = time.time_ns() - time.perf_counter_ns()
        self._kernel_ts = False
        self.sent = 0
        self.cmd_gaps = 0

    @classmethod
    def from_spec(cls, spec: Mapping[str, Any], params: Any = None, law: Any = None) -> UdpRig:
        """Build from ``{"host": ..., "port": ..., "profile": {...}, ...}`` (a `make_rig` spec).

        Parameters
        ----------
        spec : mapping
            ``host`` (default loopback), ``port`` (required), ``profile`` (a
            `RigProfile.to_dict()`), and `UdpRig` keyword arguments.
        params, law : optional
            Unused: the rig's own servo, clock and operator.

        Returns
        -------
        UdpRig
            The rig, not opened yet.
        """
        spec = dict(spec)
        host = spec.pop("host", "127.0.0.1")
        if "port" not in spec:
            raise ValueError("port: required for a udp rig")
        port = spec.pop("port")
        profile = RigProfile.from_dict(spec.pop("profile", {}) or {})
        return cls(host, port, profile, **spec)

    # --- Rig interface ------------------------------------------------------
    def open(self) -> None:
        """Bind the socket and connect it to the bridge (no datagram is sent yet).

        Returns
        -------
        None
        """
        if self._sock is not None:
            return
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        host, port = self.local
        if host is None:  # a loopback bridge (the emulator) answers to loopback only
            host = "127.0.0.1" if self.address[0] in ("127.0.0.1", "localhost") else "0.0.0.0"
        s.bind((host, port))
        s.connect(self.address)
        s.setblocking(False)
        # kernel receive time stamps: the round trip is measured to the datagram's
        # arrival, not to the next tick when the loop reads it
        self._kernel_ts = False
        if _SO_TIMESTAMPNS is not None:
            try:
                s.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                self._kernel_ts = True
            except OSError:
                pass
        self._sock = s
        self._last_rx_ns = time.perf_counter_ns()  # the link's silence counts from here

    def start_trial(self, trial_info: Mapping[str, Any] | None = None) -> None:
        """Tare the force sensor at rest, then start the trial and fetch sample 0.

        Parameters
        ----------
        trial_info : mapping, optional
            Unused by the wire format.

        Returns
        -------
        None
        """
        if self._sock is None:
            self.open()
        self._drain()
        self.link.reset_counts()
        self.calibration = Calibration(self.profile)
        self._rtt_ns.clear()
        self._sent_ns.clear()
        self._timeouts = 0
        self.sent = 0
        self.cmd_gaps = 0
        self._realtime_offset_ns = time.time_ns() - time.perf_counter_ns()
        self._last_rx_ns = time.perf_counter_ns()
        n = self.profile.tare_samples
        if n:
            volts: list[float] = []
            attempts = 0
            while len(volts) < n:
                attempts += 1
                if attempts > 2 * n + 20:
                    raise RigLost(f"tare: only {len(volts)} of {n} samples arrived")
                self._send(0.0, CMD_TARE)
                s = self._await(self._setup_wait_ns)
                if s is not None:
                    volts.append(s.force_volts)
            self.calibration.tare(volts)
        s = None
        for _ in range(5):  # START is idempotent at rest: resend if its answer is lost
            self._send(0.0, CMD_START)
            s = self._await(self._setup_wait_ns)
            if s is not None:
                break
        if s is None:
            raise RigLost("start: the rig did not answer the start command")
        if self.profile.zero_position_at_start:
            self.calibration.set_origin(s.encoder_counts)
        self._current = s
        self._timeouts = 0

    def read(self) -> tuple[float, float]:
        """Calibrated (force N, position m) of the sample answering the last command.

        Returns
        -------
        tuple of float
            (force N, position m).
        """
        s = self._current
        if s is None:
            s = self._await(self.read_timeout_ns)
            if s is None:
                raise SampleTimeout(f"no sample within {self.read_timeout_ns / 1e6:.3g} ms")
        self._current = None
        cal = self.calibration
        return cal.force_n(s.force_volts), cal.position_m(s.encoder_counts)

    def write(self, commanded_velocity_mps: float) -> None:
        """Send the commanded velocity (calibrated to volts, clamped) for the next step.

        Parameters
        ----------
        commanded_velocity_mps : float
            vc_k, m/s.

        Returns
        -------
        None
        """
        self._current = None
        self._send(self.calibration.command_v(commanded_velocity_mps), 0)

    def stop(self) -> None:
        """Command zero velocity and end the trial (sent twice: UDP may lose one).

        Returns
        -------
        None
        """
        if self._sock is None:
            return
        for _ in range(2):
            try:
                self._send(0.0, CMD_STOP)
            except OSError:
                pass
        self._current = None
        self._expect = None

    def hold_still(self, reference_mass_kg: float | None = None) -> float:
        """A static force reading between trials (the force calibration), calibrated, N.

        Sends COMMAND(REFERENCE) carrying the reference mass in ``command_volts``, or
        COMMAND(TARE) with nothing on; the rig holds still and answers with its sensor's
        reading. The reading is calibrated with the profile's gain and offset (the
        calibration's tare, taken the same way, cancels the offset). A lost answer is
        asked for again; no datagram for ``lost_after_s`` raises `RigLost`.

        Parameters
        ----------
        reference_mass_kg : float or None
            The weight on the sensor, kg (None: nothing on it).

        Returns
        -------
        float
            The force, N.
        """
        if self._sock is None:
            self.open()
        flags, value = (CMD_TARE, 0.0) if reference_mass_kg is None else (CMD_REFERENCE, float(reference_mass_kg))
        while True:  # a static reading is idempotent: resend until answered (or RigLost)
            self._send(value, flags)
            s = self._await(self._setup_wait_ns)
            if s is not None:
                return self.calibration.force_n(s.force_volts)

    def close(self) -> None:
        """Close the socket.

        Returns
        -------
        None
        """
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def stats(self) -> dict[str, Any]:
        """This trial's link counters and round-trip times (command sent → sample back).

        Returns
        -------
        dict
            Counters (see docs/rig.md) and round-trip percentiles, µs.
        """
        rtt = _percentiles_us(self._rtt_ns)
        L = self.link
        return {
            "sent": self.sent,
            "received": L.received,
            "dropped": L.dropped,
            "late": L.late,
            "duplicated": L.duplicated,
            "out_of_order": L.out_of_order,
            "malformed": L.malformed,
            "timeouts": self._timeouts,
            "rig_reported_command_gaps": self.cmd_gaps,
            "newest_seq": L.newest,
            "rtt_us_p50": rtt["p50"],
            "rtt_us_p99": rtt["p99"],
            "rtt_us_max": rtt["max"],
            "clamped_commands": self.calibration.clamped,
        }

    def provenance(self) -> dict[str, Any]:
        """Rig facts for the trial record: address, wire version, calibration.

        Returns
        -------
        dict
            Address, wire version, calibration.
        """
        return {
            "kind": "udp",
            "address": f"{self.address[0]}:{self.address[1]}",
            "wire_version": VERSION,
            "calibration": self.calibration.to_dict(),
        }

    # --- internals ----------------------------------------------------------
    def _send(self, volts: float, flags: int) -> None:
        seq = self._seq
        self._seq = (seq + 1) % SEQ_MOD
        now = time.perf_counter_ns()
        assert self._sock is not None
        self._sock.send(pack_command(Command(seq, now, volts, flags)))
        self.sent += 1
        self._expect = seq
        self._sent_ns[seq] = now
        if len(self._sent_ns) > 256:
            for old in list(self._sent_ns)[:128]:
                del self._sent_ns[old]

    def _take(self, raw: bytes, now: int) -> Sample | None:
        """Classify one datagram; return it if it answers the command in force."""
        s = unpack_sample(raw)
        if s is None:
            self.link.malformed += 1
            return None
        self._last_rx_ns = now
        kind = self.link.classify(s.seq)
        if kind == "duplicate":
            return None
        if s.status & ST_CMD_GAP:
            self.cmd_gaps += 1
        # late: it answers an older command than the last one sent (the host has
        # given up waiting for it and moved on)
        d = seq_diff(s.ack_seq, (self._seq - 1) % SEQ_MOD)
        if d < 0:
            self.link.late += 1
            return None
        if d > 0:
            self.link.malformed += 1
            return None
        if self._expect is None:
            return None
        sent = self._sent_ns.pop(s.ack_seq, None)
        if sent is not None:
            self._rtt_ns.append(now - sent)
        if s.status & (ST_SERVO_FAULT | ST_ESTOP):
            what = "emergency stop" if s.status & ST_ESTOP else "servo fault"
            raise RigLost(f"rig reports {what}")
        return s

    def _drain(self, want: bool = False) -> Sample | None:
        sock = self._sock
        assert sock is not None
        found = None
        while True:
            try:
                raw, anc, _, _ = sock.recvmsg(64, 64)
            except (BlockingIOError, InterruptedError):
                return found
            except ConnectionRefusedError:
                # ICMP port unreachable from an earlier send: nobody listens (yet)
                continue
            now = time.perf_counter_ns()
            arrived = now
            for level, typ, data in anc:
                if level == socket.SOL_SOCKET and typ == _SO_TIMESTAMPNS:
                    sec, nsec = _TIMESPEC.unpack_from(data)
                    arrived = min(now, sec * 1_000_000_000 + nsec - self._realtime_offset_ns)
            s = self._take(raw, arrived)
            if s is not None and want:
                found = s
                want = False
                self._expect = None
            elif s is not None:
                self._expect = None

    @property
    def _setup_wait_ns(self) -> int:
        # tare and start are not paced: wait longer than a step, but give up on one
        # datagram (and resend) well before the link counts as lost
        return min(max(self.read_timeout_ns, 5_000_000), self.lost_after_ns // 2)

    def _await(self, timeout_ns: int) -> Sample | None:
        """Wait up to timeout_ns for the answer to the last command; None on timeout.

        Raises RigLost when nothing at all has arrived for lost_after_s.
        """
        sock = self._sock
        assert sock is not None
        deadline = time.perf_counter_ns() + timeout_ns
        while True:
            s = self._drain(want=True)
            if s is not None:
                return s
            now = time.perf_counter_ns()
            if now - self._last_rx_ns > self.lost_after_ns:
                raise RigLost(
                    f"rig lost: no datagram for {(now - self._last_rx_ns) / 1e6:.1f} ms "
                    f"(lost_after_s={self.lost_after_ns / 1e9:g})"
                )
            left = deadline - now
            if left <= 0:
                self._timeouts += 1
                return None
            select.select([sock], [], [], left / 1e9)
