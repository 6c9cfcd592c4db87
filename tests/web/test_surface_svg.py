"""The optimizer's map on the runner: cells coloured by the model's mean, the tried points and the best where they belong."""

from __future__ import annotations

import re

from app.dashboard.surface_svg import BOTTOM, HEIGHT, LEFT, RIGHT, SCALE, TOP, WIDTH, colour, surface_map


def _hex(rgb):
    return "#" + "".join(f"{c:02x}" for c in rgb)


def test_the_map_colours_low_dark_and_high_yellow_and_places_the_points():
    xs, ys = [0.0, 1.0, 2.0], [10.0, 20.0]
    mean = [[0.1, 0.2, 0.3], [0.4, 0.5, 0.9]]  # mean[row of ys][column of xs]
    svg = str(surface_map("m1", "m2", xs, ys, mean, tried=[(0.0, 10.0), (2.0, 20.0)], best=(1.0, 15.0)))
    cells = re.findall(r'<rect x="([\d.]+)" y="([\d.]+)" width="[\d.]+" height="[\d.]+" fill="(#[0-9a-f]{6})"/>', svg)
    grid = cells[:6]
    low, high = _hex(SCALE[0]), _hex(SCALE[-1])
    assert grid[0][2] == low  # (xs[0], ys[0]): the lowest mean
    assert grid[5][2] == high  # (xs[2], ys[1]): the highest
    assert float(grid[5][1]) < float(grid[0][1])  # the higher m2 row is drawn above
    pw, ph = WIDTH - LEFT - RIGHT, HEIGHT - TOP - BOTTOM
    tried = re.findall(r'<circle class="tried" cx="([\d.]+)" cy="([\d.]+)"', svg)
    assert [(float(x), float(y)) for x, y in tried] == [(LEFT, TOP + ph), (LEFT + pw, TOP)]
    assert 'data-points="2"' in svg and 'class="best"' in svg and "recommended: m1 1, m2 15" in svg
    assert "m1 (kg)" in svg and "m2 (kg)" in svg


def test_the_scale_runs_between_its_anchors():
    assert colour(0.0) == _hex(SCALE[0])
    assert colour(1.0) == colour(7.0) == _hex(SCALE[-1])
