"""The UDP wire format, the host's link accounting and the loop over UDP (wire.py, udp_rig.py, rig_emulator.py)."""

import contextlib
import json
import os
import subprocess
import sys
import time

import pytest

from sim_backend import AssistParams, ConstantMass
from sim_backend.rig_calibration import RigProfile
from sim_backend.rig_emulator import RigEmulator
from sim_backend.simulated_rig import SimulatedRig
from sim_backend.trial_runner import run_trial
from sim_backend.udp_rig import LinkCounters
from sim_backend.wire import (
    CMD_STOP,
    COMMAND_STRUCT,
    SAMPLE_STRUCT,
    Command,
    Sample,
    pack_command,
    pack_sample,
    seq_diff,
    unpack_command,
    unpack_sample,
)

PARAMS = AssistParams()
LAW = ConstantMass(0.5)
PROFILE = RigProfile(tare_samples=100)


def test_sample_layout_is_fixed_little_endian():
    raw = pack_sample(Sample(seq=1, t_ns=2, force_volts=1.0, encoder_counts=-3, ack_seq=4, status=5))
    assert len(raw) == SAMPLE_STRUCT.size == 36
    assert raw.hex() == ("414c0101010000000200000000000000000000000000f03ffdffffff0400000005000000")
    assert unpack_sample(raw) == Sample(1, 2, 1.0, -3, 4, 5)


def test_command_layout_is_fixed_little_endian():
    raw = pack_command(Command(seq=7, t_ns=8, command_volts=-2.0, flags=CMD_STOP))
    assert len(raw) == COMMAND_STRUCT.size == 28
    assert raw.hex() == "414c010207000000080000000000000000000000000000c004000000"
    assert unpack_command(raw) == Command(7, 8, -2.0, CMD_STOP)


def test_foreign_datagrams_are_rejected():
    good = pack_sample(Sample(0, 0, 0.0, 0, 0))
    assert unpack_sample(good[:-1]) is None
    assert unpack_sample(b"XX" + good[2:]) is None
    assert unpack_sample(good[:2] + b"\x02" + good[3:]) is None  # version 2
    assert unpack_command(good) is None  # a sample is not a command


def test_sequence_arithmetic_wraps():
    assert seq_diff(0, 2**32 - 1) == 1
    assert seq_diff(2**32 - 1, 0) == -1


def test_link_counters_classify_gaps_duplicates_and_reordering():
    c = LinkCounters()
    for s in (0, 1, 3, 3, 2, 6):
        c.classify(s)
    # 2 arrived after 3: out of order, no longer dropped; 4 and 5 never came
    assert (c.dropped, c.duplicated, c.out_of_order, c.received) == (2, 1, 1, 6)


@pytest.fixture
def emulator():
    made = []

    def make(**kw):
        emu = RigEmulator(SimulatedRig.from_spec({"subject_seed": 3}, PARAMS), PROFILE, **kw).start()
        made.append(emu)
        return emu

    yield make
    for emu in made:
        emu.shutdown()


def _udp_spec(emu, **kw):
    host, port = emu.address
    spec = {
        "kind": "udp",
        "host": host,
        "port": port,
        "profile": PROFILE.to_dict(),
        "read_timeout_s": 0.02,
        "lost_after_s": 0.5,
    }
    spec.update(kw)
    return spec


def test_dropped_samples_are_counted_exactly(emulator):
    emu = emulator(drop_every=50)
    rec = run_trial(_udp_spec(emu), PARAMS, LAW, 1.0, paced=False, max_consecutive_misses=5)
    link = rec.link
    assert rec.fault is None
    # the emulator drops seq 49, 99, ...: every one below the newest seq seen is a gap
    assert link["dropped"] == (link["newest_seq"] + 1) // 50 > 0
    assert link["duplicated"] == link["out_of_order"] == 0
    assert rec.timing.sample_timeouts >= 1  # the drops inside the trial were misses


def test_duplicated_samples_are_counted_exactly(emulator):
    emu = emulator(duplicate_every=40)
    rec = run_trial(_udp_spec(emu), PARAMS, LAW, 0.5, paced=False)
    assert rec.fault is None
    unread = _unread(emu, rec)
    assert rec.link["duplicated"] == emu.counts["duplicated"] - unread > 0
    assert rec.link["dropped"] == 0


def _settle(emu, sent):
    """Wait until the emulator's thread has handled every command the host sent."""
    deadline = time.monotonic() + 2.0
    while emu.counts["commands"] < sent and time.monotonic() < deadline:
        time.sleep(0.005)
    time.sleep(0.01)  # and finished answering the last one


def _unread(emu, rec):
    """Duplicates the host never read: those answering the two STOP commands at the end."""
    _settle(emu, rec.link["sent"])
    last = rec.link["newest_seq"]
    return sum(1 for s in range(last + 1, emu.seq) if s % 40 == 39)


def test_late_samples_are_counted_and_not_used(emulator):
    emu = emulator(delay_every=100, delay_s=0.01)
    rec = run_trial(_udp_spec(emu, read_timeout_s=0.002), PARAMS, LAW, 1.0, paced=False, max_consecutive_misses=50)
    assert rec.fault is None
    delayed = emu.counts["delayed"]
    assert delayed >= 10
    # each delayed sample timed out, then arrived after newer ones: late and out of order
    # (on a loaded machine the host may start a read so late that the delayed sample is
    # already there and nothing was missed: in the full suite that was 2 of 11 once)
    assert rec.link["late"] >= delayed // 2
    assert rec.link["out_of_order"] >= delayed // 2
    # in flight when the trial ends: the last delayed sample, and on a loaded machine the
    # last regular one too
    assert rec.link["dropped"] <= 2


def test_stalled_rig_faults_the_trial_and_commands_zero(emulator):
    emu = emulator(stall_after_s=0.3)
    rec = run_trial(
        _udp_spec(emu, read_timeout_s=0.002, lost_after_s=0.05),
        PARAMS,
        LAW,
        2.0,
        paced=False,
        max_consecutive_misses=1000,
    )
    assert rec.fault is not None and rec.fault.reason.startswith("rig lost: no datagram for")
    assert 0.3 <= rec.fault.time <= 0.4
    deadline = time.monotonic() + 2.0  # the emulator's thread may not have read it yet
    while not emu.last_command.flags & CMD_STOP and time.monotonic() < deadline:
        time.sleep(0.005)
    assert emu.last_command.flags & CMD_STOP and emu.last_command.command_volts == 0.0


def test_servo_alarm_faults_the_trial(emulator):
    emu = emulator(fault_after_s=0.2)
    rec = run_trial(_udp_spec(emu), PARAMS, LAW, 1.0, paced=False)
    assert rec.fault.reason == "rig reports servo fault"
    assert rec.fault.time == pytest.approx(0.2, abs=2e-3)


def test_tare_and_origin_remove_sensor_offset_and_encoder_position(emulator):
    emu = emulator(sensor_offset_v=0.25, origin_counts=987_654, noise_v=0.002)
    rec = run_trial(_udp_spec(emu), PARAMS, LAW, 0.2, paced=False)
    cal = rec.provenance["calibration"]
    # tare: mean of 100 samples of N(0.25, 0.002) -> within 5 standard errors
    assert cal["force_offset_v"] == pytest.approx(0.25, abs=5 * 0.002 / 10)
    assert cal["origin_counts"] == 987_654
    assert rec.result.x[0] == 0.0


@contextlib.contextmanager
def _emulator_process(*args):
    """`python -m sim_backend.rig_emulator` on a free loopback port; yields the port.

    On exit it is terminated and its JSON counters are left in
    `_emulator_process.counters`.
    """
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sim_backend.rig_emulator",
            "--port",
            "0",
            "--subject-seed",
            "3",
            "--profile",
            json.dumps(PROFILE.to_dict()),
            "--exit-after",
            "60",
            *args,
        ],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        line = proc.stdout.readline()
        assert line.startswith("listening on 127.0.0.1:")
        yield int(line.rsplit(":", 1)[1])
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=10)
        _emulator_process.counters = json.loads(out.strip().splitlines()[-1])


def test_whole_loop_paced_over_udp_loses_no_sequence_numbers():
    """2 s paced against the emulator in its own process, on loopback."""
    with _emulator_process() as port:
        spec = {
            "kind": "udp",
            "host": "127.0.0.1",
            "port": port,
            "profile": PROFILE.to_dict(),
            "read_timeout_s": 0.0008,
            "lost_after_s": 1.0,
        }
        # other jobs share the 2 cores: misses are reported, not asserted zero
        rec = run_trial(spec, PARAMS, LAW, 2.0, paced=True, max_consecutive_misses=10_000)
    emu = _emulator_process.counters
    link = rec.link
    print("\npaced UDP:", rec.timing.to_dict(), link)
    assert rec.fault is None and len(rec.result) == 2001
    assert link["dropped"] == link["duplicated"] == link["out_of_order"] == 0
    assert emu["commands"] == link["sent"] and emu["command_gaps"] == 0
    assert link["late"] <= link["timeouts"]


def test_stalled_rig_with_default_limits_faults_within_tens_of_ms():
    """Paced, default timeouts, the emulator in its own process stalling at 0.2 s."""
    # A paced loop on a loaded 2-core machine can miss 20 deadlines on its own (the loop
    # then faults correctly, but not for the reason under test): try again, at most twice.
    for _attempt in range(3):
        with _emulator_process("--stall-after", "0.2") as port:
            spec = {"kind": "udp", "host": "127.0.0.1", "port": port, "profile": PROFILE.to_dict()}
            rec = run_trial(spec, PARAMS, LAW, 1.0, paced=True)
        if rec.fault is not None and rec.fault.reason != "20 consecutive deadline misses":
            break
    reason = rec.fault.reason
    assert reason == "20 consecutive deadline misses (no sample from the rig)" or reason.startswith("rig lost")
    # The stall is at 0.2 s of the emulator's wall clock; under CPU contention fewer steps
    # fit in that time, so the fault may come a little before 0.2 s of trial time, but
    # never later than tens of milliseconds after it.
    assert 0.05 <= rec.fault.time <= 0.3, rec.fault
