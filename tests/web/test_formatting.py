"""One formatting of scale values and weights: the pages' filters (app/web/formatting.py)
and the tablet's script (static/js/format.js) give the same text for the same value."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from app.web.formatting import kg, scale_value, significant, weight

FORMAT_JS = Path(__file__).resolve().parents[2] / "static" / "js" / "format.js"
SCALE = [-3, -2, -1, 0, 1, 2, 3]
MASSES = [0.01, 0.05, 0.1, 0.09, 0.025, 0.5, 2.0, 6.0, 0.115]


def test_scale_values_read_as_on_the_tablet():
    assert [scale_value(v) for v in SCALE] == ["−3", "−2", "−1", "0", "+1", "+2", "+3"]
    assert scale_value(None) == "–"


def test_weights_have_one_precision():
    assert [weight(v) for v in (0.1, 0.05, 0.025, 2)] == ["0.10 kg", "0.05 kg", "0.025 kg", "2.00 kg"]
    assert kg(0.1) == "0.10" and kg(None) == "–"


def test_significant_digits_in_plain_notation():
    assert significant(0.000123456) == "0.000123"
    assert significant(63.12345) == "63.1"
    assert significant(1523.4) == "1523"
    assert significant(0.0) == "0"
    assert significant(float("nan")) == "–"


@pytest.mark.skipif(shutil.which("node") is None, reason="needs node to run the tablet's script")
def test_the_tablet_script_applies_the_same_rules():
    script = (
        f"const f = require({json.dumps(str(FORMAT_JS))});"
        f"console.log(JSON.stringify({{scale: {SCALE}.map(f.scaleValue), kg: {MASSES}.map(f.weight)}}));"
    )
    out = json.loads(subprocess.run(["node", "-e", script], capture_output=True, text=True, check=True).stdout)
    assert out["scale"] == [scale_value(v) for v in SCALE]
    assert out["kg"] == [weight(v) for v in MASSES]
