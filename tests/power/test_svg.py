"""The power curves: one chart per measure, power against N, the 0.8 line, names escaped."""

from __future__ import annotations

import re

import pytest

from app.power.svg import power_curves

pytestmark = pytest.mark.nodb


def _test(name, effect, kind, powers):
    return {
        "name": name,
        "measure": "m",
        "effect": effect,
        "kind": kind,
        "by_n": [{"n": n, "power": p, "ci": [p, p], "studies": 10} for n, p in zip((6, 10, 20), powers)],
    }


def test_one_chart_per_measure_with_the_target_and_a_line_per_test():
    result = {
        "subjects": [6, 10, 20],
        "tests": [
            _test("Peak load force (N): mass × size — mass", "mass", "anova", [0.2, 0.5, 0.9]),
            _test("Peak load force (N): mass × size — size", "size", "anova", [0.9, 1.0, 1.0]),
            _test("Peak load force (N): paired t — 1.a vs <m1=0.5>", "1.a vs <m1=0.5>", "paired", [0.1, 0.3, 0.6]),
        ],
    }
    figures = [str(f) for f in power_curves(result)]
    assert len(figures) == 2  # the ANOVA effects, and the paired comparisons
    assert "Peak load force (N) — paired t" in figures[1]
    assert figures[0].count("<polyline") == 2 and figures[1].count("<polyline") == 1
    for f in figures:
        assert 'class="target"' in f and "power 0.8" in f
    # the first test's line: N 6 → 20 left to right, power 0.2 → 0.9 bottom to top
    points = re.search(r'<polyline[^>]*points="([^"]+)"', figures[0]).group(1).split()
    xs, ys = zip(*((float(a), float(b)) for a, b in (p.split(",") for p in points)))
    assert xs[0] < xs[1] < xs[2] and ys[0] > ys[1] > ys[2]
    # the target line sits at 0.8 of the plot's height
    target_y = float(re.search(r'class="target"[^>]*y1="([\d.]+)"', figures[0]).group(1))
    zero_y, one_y = 14 + 206, 14
    assert target_y == pytest.approx(zero_y - 0.8 * (zero_y - one_y), abs=0.1)
    assert "<m1=0.5>" not in figures[1] and "&lt;m1=0.5&gt;" in figures[1]
