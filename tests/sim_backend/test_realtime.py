"""RealtimeLoop pacing, faults, streaming and the own-process runner (realtime_loop.py, trial_runner.py)."""

import threading
import time

import numpy as np
import pytest

from sim_backend import AssistParams, ConstantMass, ForceTrace
from sim_backend.realtime_loop import SIGNALS, RealtimeLoop
from sim_backend.rig import SampleTimeout
from sim_backend.simulated_rig import SimulatedRig
from sim_backend.trial_runner import TrialProcess, run_trial

PARAMS = AssistParams()
LAW = ConstantMass(0.5)
SIM = {"kind": "sim", "subject_seed": 3, "box": "medium"}
# other engineers' tests share the 2 cores: don't fault a trial on scheduling hiccups
LENIENT = {"max_consecutive_misses": 10_000}


def _concat(chunks):
    return {name: np.concatenate([c.signals[name] for c in chunks]) for name in SIGNALS}


def test_paced_trial_keeps_time_and_streams_every_sample():
    chunks = []
    t = time.perf_counter()
    rec = run_trial(SIM, PARAMS, LAW, 0.5, paced=True, on_samples=chunks.append, chunk_size=64, **LENIENT)
    wall = time.perf_counter() - t
    assert rec.fault is None and len(rec.result) == 501
    assert 0.5 <= rec.timing.wall_s < 0.5 + 0.25 and wall < 3.0
    assert [c.start for c in chunks] == list(range(0, 501, 64))
    streamed = _concat(chunks)
    for name in SIGNALS:
        np.testing.assert_array_equal(streamed[name], getattr(rec.result, name))
    t_ = rec.timing
    assert t_.steps == 501 and t_.lateness_us_p50 < 1000.0
    assert t_.lateness_us_p50 <= t_.lateness_us_p99 <= t_.lateness_us_max


def test_abort_faults_the_trial_and_stops_the_rig():
    rig = SimulatedRig(ForceTrace([1.0] * 5000), PARAMS)
    stop = threading.Event()

    def on_samples(chunk):
        if chunk.start >= 100:
            stop.set()

    rec = run_trial(rig, PARAMS, LAW, 5.0, paced=True, on_samples=on_samples, chunk_size=50, stop_event=stop, **LENIENT)
    assert rec.fault.reason == "aborted" and rec.fault.step == 150
    assert len(rec.result) == 150 and not rig.running


class SlowRig(SimulatedRig):
    """Takes 3 ms to answer from step 100 on: every step misses its deadline."""

    def read(self):
        if self.k >= 100:
            time.sleep(0.003)
        return super().read()


def test_a_run_of_deadline_misses_faults_the_trial():
    rig = SlowRig(ForceTrace([1.0] * 2000), PARAMS)
    rec = run_trial(rig, PARAMS, LAW, 2.0, paced=True, max_consecutive_misses=5)
    assert rec.fault.reason == "5 consecutive deadline misses"
    assert 100 <= rec.fault.step <= 110 and not rig.running
    assert rec.timing.longest_miss_run == 5


class TimeoutRig(SimulatedRig):
    def read(self):
        if 10 <= self.k < 13 and not getattr(self, "_missed", {}).get(self.k):
            self.__dict__.setdefault("_missed", {})[self.k] = True
            raise SampleTimeout("no sample")
        return super().read()


def test_a_missing_sample_is_held_and_counted():
    rig = TimeoutRig(ForceTrace(np.linspace(0, 1, 100)), PARAMS)
    rec = run_trial(rig, PARAMS, LAW, 0.05, paced=False)
    assert rec.fault is None and rec.timing.sample_timeouts == 3 and rec.timing.misses == 3
    # the missing steps reuse the last sample read (step 9's force)
    assert np.all(rec.result.force[10:13] == rec.result.force[9])


def test_callback_error_still_commands_zero():
    rig = SimulatedRig(ForceTrace([1.0] * 100), PARAMS)

    def boom(chunk):
        raise RuntimeError("display went away")

    with pytest.raises(RuntimeError, match="display went away"):
        run_trial(rig, PARAMS, LAW, 0.1, paced=False, on_samples=boom, chunk_size=10)
    assert not rig.running


def test_unstable_parameters_are_never_driven():
    with pytest.raises(ValueError, match="^params: outside the stable region"):
        RealtimeLoop(SimulatedRig(ForceTrace([0.0]), PARAMS), AssistParams(gain=5000.0), LAW, 1.0)


def test_trial_in_its_own_process_streams_chunks_back():
    chunks = []
    rec = run_trial(
        SIM,
        PARAMS,
        LAW,
        0.5,
        paced=True,
        in_process=False,
        on_samples=chunks.append,
        trial_info={"trial": 1},
        **LENIENT,
    )
    assert rec.fault is None and len(rec.result) == 501
    assert sum(len(c) for c in chunks) == 501
    np.testing.assert_array_equal(_concat(chunks)["force"], rec.result.force)
    assert rec.provenance["rig_spec"] == SIM


def test_own_process_trial_can_be_aborted():
    proc = TrialProcess(SIM, PARAMS, LAW, 10.0, paced=True, **LENIENT).start()
    n = 0
    for chunk in proc.chunks():
        n += len(chunk)
        if n >= 200:
            proc.abort()
    proc.close()
    assert proc.recording.fault.reason == "aborted"
    assert len(proc.recording.result) < 1000


def test_summary_and_chunks_are_json():
    import json

    chunks = []
    rec = run_trial(SIM, PARAMS, LAW, 0.1, paced=False, on_samples=chunks.append)
    summary = json.loads(json.dumps(rec.summary(), allow_nan=False))
    assert summary["timing"]["lateness_us_p99"] is None  # unpaced: no ticks
    assert summary["provenance"]["rig_spec"] == SIM
    row = json.loads(json.dumps(chunks[0].to_json(), allow_nan=False))
    assert row["start"] == 0 and len(row["force"]) == 50


def test_own_process_needs_a_picklable_spec():
    with pytest.raises(ValueError, match="^rig: a spec dict"):
        run_trial(SimulatedRig(ForceTrace([0.0]), PARAMS), PARAMS, LAW, 0.1, in_process=False)
