"""Live traces: the decimated chunk file a stream tails, the rig setting."""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.sessions import live
from app.sessions.rig import RigConfig, rig_spec


class _Chunk:
    def __init__(self, start, n):
        t = (start + np.arange(n)) * 0.001
        self.start = start
        self.signals = {"t": t, "force": t * 2, "x": t * 3, "v": np.full(n, np.nan)}


def test_writer_keeps_every_tenth_sample_on_the_global_grid(tmp_path):
    path = live.live_path(tmp_path, 7)
    writer = live.LiveTraceWriter(path)
    for start in range(0, 300, 75):  # chunk boundaries off the decimation grid
        writer(_Chunk(start, 75))
    writer.close()
    lines, offset = live.read_from(path, 0)
    ts = [t for line in lines for t in json.loads(line)["t"]]
    assert ts == pytest.approx([k * 0.01 for k in range(30)], abs=1e-9)
    assert json.loads(lines[0])["v"][0] is None  # NaN → null, valid JSON
    assert live.read_from(path, offset) == ([], offset)
    with open(path, "a") as f:
        f.write('{"t": [1.0]')  # a line being written: not read until complete
    assert live.read_from(path, offset) == ([], offset)


def test_stored_trace_and_missing_file(tmp_path):
    signals = {name: np.arange(5001, dtype=np.float32) for name in live.TRACE_SIGNALS}
    assert len(live.stored_trace(signals)["t"]) == 501
    assert live.read_from(tmp_path / "none.jsonl", 0) == ([], 0)


def test_rig_setting_chooses_the_spec(settings):
    assert RigConfig.from_settings(settings).mode == "sim"
    condition = {"box": {"name": "large", "length_cm": 16, "width_cm": 6, "height_cm": 5}}
    assert rig_spec(1, condition)["kind"] == "sim"
    udp = rig_spec(
        1, condition, config=RigConfig(mode="udp", host="10.0.0.2", port=6000), rig_profile={"force_gain": 1.0}
    )
    assert udp == {"kind": "udp", "host": "10.0.0.2", "port": 6000, "profile": {"force_gain": 1.0}}
    assert RigConfig(mode="sim-paced").paced and not RigConfig().paced
