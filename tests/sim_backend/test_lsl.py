"""LSL outlets read back through inlets on this machine (lsl.py)."""

import sys
import uuid

import numpy as np
import pylsl
import pytest

from sim_backend import AssistParams, ConstantMass
from sim_backend.lsl import LslOutlets, LslUnavailable, import_pylsl
from sim_backend.trial_runner import run_trial

PARAMS = AssistParams()


def _inlet(source_id):
    found = pylsl.resolve_byprop("source_id", source_id, 1, 5.0)
    assert found, f"stream {source_id} not found on this machine"
    inlet = pylsl.StreamInlet(found[0], max_buflen=10)
    inlet.open_stream(5.0)
    return inlet


def _pull(inlet, n, timeout=5.0):
    values, stamps = [], []
    for _ in range(int(timeout / 0.05)):
        chunk, ts = inlet.pull_chunk(timeout=0.05)
        values += chunk
        stamps += ts
        if len(values) >= n:
            break
    return values, stamps


def test_trial_streams_force_position_command_and_markers():
    sid = f"test-{uuid.uuid4().hex[:8]}"
    outlets = LslOutlets(name="AssistLabTest", source_id=sid)
    inlets = {what: _inlet(f"{sid}-{what}") for what in ("Force", "Position", "Command", "Markers")}
    try:
        rec = run_trial(
            {"kind": "sim", "subject_seed": 3},
            PARAMS,
            ConstantMass(0.5),
            0.5,
            paced=False,
            lsl=outlets,
            trial_info={"trial": 7},
        )
        n = len(rec.result)
        for what, signal in (("Force", "force"), ("Position", "x"), ("Command", "vc")):
            values, stamps = _pull(inlets[what], n)
            assert len(values) == n, what
            # exact: float64 channels carry the recorded values unchanged
            np.testing.assert_array_equal(np.ravel(values), getattr(rec.result, signal))
            # stamped with each sample's read time on LSL's clock (1 ms rounding slack)
            expected = outlets.lsl_time(rec.read_ns)
            np.testing.assert_allclose(stamps, expected, rtol=0, atol=1e-3)
        markers, _ = _pull(inlets["Markers"], 2)
        assert [m[0].split(" ")[0] for m in markers] == ["trial_start", "trial_end"]
        assert '"trial": 7' in markers[0][0]
    finally:
        for inlet in inlets.values():
            inlet.close_stream()
        del inlets
        outlets.close()


def test_missing_pylsl_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "pylsl", None)
    with pytest.raises(LslUnavailable, match=r"assistlab\[lsl\]"):
        import_pylsl()
