"""The UDP wire format (version 1) between the host and the rig PC's DAQ bridge.

All fields little-endian, no padding (the byte tables are in docs/rig.md)::

    header (16 B)   magic "AL" | version u8 = 1 | kind u8 | seq u32 | t_ns u64
    SAMPLE  (36 B)  header(kind=1) | force_volts f64 | encoder_counts i32 | ack_seq u32
                    | status u16 | reserved u16
    COMMAND (28 B)  header(kind=2) | command_volts f64 | flags u16 | reserved u16

A COMMAND with ``CMD_REFERENCE`` is a static reading for the force calibration: the rig
holds still and answers with its sensor's reading; ``command_volts`` then carries the
reference mass in kg, which a real bridge ignores (the weight is on the handle) and the
emulator uses to put the weight on its simulated sensor.

The host sends one COMMAND a step; the bridge answers each with one SAMPLE whose
``ack_seq`` is that command's ``seq``. ``seq`` counts each sender's datagrams (wrapping
at 2**32), ``t_ns`` is the sender's monotonic clock. The values are raw (volts, counts);
`sim_backend.rig_calibration.Calibration` turns them into newtons and metres.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

__all__ = [
    "MAGIC",
    "VERSION",
    "KIND_SAMPLE",
    "KIND_COMMAND",
    "SAMPLE_STRUCT",
    "COMMAND_STRUCT",
    "SEQ_MOD",
    "CMD_TARE",
    "CMD_START",
    "CMD_STOP",
    "CMD_REFERENCE",
    "ST_RUNNING",
    "ST_SERVO_FAULT",
    "ST_ESTOP",
    "ST_CMD_GAP",
    "ST_CLAMPED",
    "ST_TARE",
    "ST_REFERENCE",
    "Sample",
    "Command",
    "pack_sample",
    "unpack_sample",
    "pack_command",
    "unpack_command",
    "seq_diff",
]

MAGIC = b"AL"
VERSION = 1
KIND_SAMPLE = 1
KIND_COMMAND = 2

SAMPLE_STRUCT = struct.Struct("<2sBBIQdiIHH")  # 36 bytes
COMMAND_STRUCT = struct.Struct("<2sBBIQdHH")  # 28 bytes
assert SAMPLE_STRUCT.size == 36 and COMMAND_STRUCT.size == 28

# COMMAND flags (host -> rig)
CMD_TARE = 0x0001  # hold still, answer with a sample at rest (plant frozen, no push)
CMD_START = 0x0002  # begin a trial: plant at rest at zero, subject clock t = 0; answer sample 0
CMD_STOP = 0x0004  # zero velocity, end the trial; command_volts is ignored (0 V)
# hold still (zero velocity), answer with a static sample: the force calibration's reading
# with the reference weight on the handle; command_volts carries its mass in kg (only an
# emulator reads it: on a real rig the weight is physically there)
CMD_REFERENCE = 0x0008

# SAMPLE status flags (rig -> host)
ST_RUNNING = 0x0001  # a trial is running (between START and STOP)
ST_SERVO_FAULT = 0x0002  # the servo amplifier reports an alarm
ST_ESTOP = 0x0004  # the emergency stop is pressed
ST_CMD_GAP = 0x0008  # the rig saw a gap in command seq since its previous sample
ST_CLAMPED = 0x0010  # the rig clamped the command at its own limit
ST_TARE = 0x0020  # a tare sample (answer to CMD_TARE)
ST_REFERENCE = 0x0040  # a static sample with the reference weight on (answer to CMD_REFERENCE)

#: Sequence numbers wrap at 2**32.
SEQ_MOD = 1 << 32


@dataclass(frozen=True)
class Sample:
    """One rig → host datagram.

    Parameters
    ----------
    seq, t_ns, force_volts, encoder_counts, ack_seq, status
        The SAMPLE fields (module docstring, docs/rig.md).
    """

    seq: int
    t_ns: int
    force_volts: float
    encoder_counts: int
    ack_seq: int
    status: int = 0


@dataclass(frozen=True)
class Command:
    """One host → rig datagram.

    Parameters
    ----------
    seq, t_ns, command_volts, flags
        The COMMAND fields.
    """

    seq: int
    t_ns: int
    command_volts: float
    flags: int = 0


def pack_sample(s: Sample) -> bytes:
    """Encode a SAMPLE datagram.

    Parameters
    ----------
    s : Sample
        The sample.

    Returns
    -------
    bytes
        36 bytes.
    """
    return SAMPLE_STRUCT.pack(
        MAGIC,
        VERSION,
        KIND_SAMPLE,
        s.seq % SEQ_MOD,
        s.t_ns,
        s.force_volts,
        s.encoder_counts,
        s.ack_seq % SEQ_MOD,
        s.status,
        0,
    )


def unpack_sample(buf: bytes) -> Sample | None:
    """Decode a SAMPLE datagram; None if it is not one (wrong size, magic, version, kind).

    Parameters
    ----------
    buf : bytes
        A datagram.

    Returns
    -------
    Sample or None
        The sample, or None if it is not a version-1 SAMPLE.
    """
    if len(buf) != SAMPLE_STRUCT.size:
        return None
    magic, ver, kind, seq, t_ns, fv, counts, ack, status, _ = SAMPLE_STRUCT.unpack(buf)
    if magic != MAGIC or ver != VERSION or kind != KIND_SAMPLE:
        return None
    return Sample(seq, t_ns, fv, counts, ack, status)


def pack_command(c: Command) -> bytes:
    """Encode a COMMAND datagram.

    Parameters
    ----------
    c : Command
        The command.

    Returns
    -------
    bytes
        28 bytes.
    """
    return COMMAND_STRUCT.pack(MAGIC, VERSION, KIND_COMMAND, c.seq % SEQ_MOD, c.t_ns, c.command_volts, c.flags, 0)


def unpack_command(buf: bytes) -> Command | None:
    """Decode a COMMAND datagram; None if it is not one.

    Parameters
    ----------
    buf : bytes
        A datagram.

    Returns
    -------
    Command or None
        The command, or None if it is not a version-1 COMMAND.
    """
    if len(buf) != COMMAND_STRUCT.size:
        return None
    magic, ver, kind, seq, t_ns, volts, flags, _ = COMMAND_STRUCT.unpack(buf)
    if magic != MAGIC or ver != VERSION or kind != KIND_COMMAND:
        return None
    return Command(seq, t_ns, volts, flags)


def seq_diff(a: int, b: int) -> int:
    """Difference a − b of two sequence numbers, wrapping at 2**32.

    Parameters
    ----------
    a, b : int
        Sequence numbers.

    Returns
    -------
    int
        a − b in −2**31 .. 2**31 − 1.
    """
    d = (a - b) % SEQ_MOD
    return d - SEQ_MOD if d >= SEQ_MOD // 2 else d
