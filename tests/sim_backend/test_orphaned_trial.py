"""A trial process whose server is killed (SIGKILL, no clean-up) stops and commands zero.

The parent is a real process running a paced 30 s trial over UDP against the emulator;
it is killed with SIGKILL mid-trial. Its trial process must then abort at once (it is
not killed: it ends the trial itself, so the rig's last command is STOP at 0 V) and
exit, instead of going on commanding the rig until the trial's planned end (120 s).
After the STOP it still finishes its recording (the first use of scipy's filters takes
seconds on a busy machine), so only the rig's side is timed tightly.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from sim_backend import AssistParams
from sim_backend.rig_calibration import RigProfile
from sim_backend.rig_emulator import RigEmulator
from sim_backend.simulated_rig import SimulatedRig
from sim_backend.wire import CMD_STOP

PROFILE = RigProfile(tare_samples=50)

PARENT = textwrap.dedent(
    """
    import sys
    from sim_backend import AssistParams, ConstantMass
    from sim_backend.trial_runner import TrialProcess

    spec = {"kind": "udp", "host": "127.0.0.1", "port": int(sys.argv[1]), "profile": eval(sys.argv[2]),
            "lost_after_s": 60.0}
    proc = TrialProcess(spec, AssistParams(), ConstantMass(0.5), 120.0, paced=True,
                        max_consecutive_misses=100_000).start()
    print(proc._proc.pid, flush=True)
    proc.wait()
    """
)


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state not in ("Z", "X")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc; the watchdog itself is portable")
def test_a_trial_process_stops_and_commands_zero_when_its_server_is_killed():
    emulator = RigEmulator(SimulatedRig.from_spec({"subject_seed": 3}, AssistParams()), PROFILE).start()
    parent = subprocess.Popen(
        [sys.executable, "-c", PARENT, str(emulator.address[1]), repr(PROFILE.to_dict())],
        stdout=subprocess.PIPE,
        text=True,
    )
    child = None
    try:
        child = int(parent.stdout.readline())
        deadline = time.monotonic() + 60
        while emulator.counts["commands"] < 1000:  # the trial is running: about a second of it
            assert time.monotonic() < deadline, "the trial never started"
            assert parent.poll() is None, "the parent ended before the trial started"
            time.sleep(0.05)
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(timeout=10)
        killed_at = time.monotonic()
        # the rig is commanded zero within a second, and nothing commands it afterwards
        while not (emulator.last_command.flags & CMD_STOP) and time.monotonic() - killed_at < 5:
            time.sleep(0.01)
        stopped_after = time.monotonic() - killed_at
        last = emulator.last_command
        assert last.flags & CMD_STOP and last.command_volts == 0.0, f"the rig still runs: last command {last}"
        assert stopped_after < 1.0, stopped_after
        commands = emulator.counts["commands"]
        time.sleep(0.5)
        assert emulator.counts["commands"] == commands
        # and the process ends by itself, long before the trial's planned 120 s
        while _alive(child) and time.monotonic() - killed_at < 60:
            time.sleep(0.1)
        assert not _alive(child), "the orphaned trial process did not exit"
    finally:
        if parent.poll() is None:
            parent.kill()
        if child is not None and _alive(child):
            os.kill(child, signal.SIGKILL)
        emulator.shutdown()
