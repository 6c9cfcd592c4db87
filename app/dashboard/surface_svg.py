"""The optimizer's map drawn on the server as SVG: the model's mean over two parameters, the points tried."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from markupsafe import Markup, escape

WIDTH, HEIGHT = 340, 270
LEFT, RIGHT, TOP, BOTTOM = 52, 58, 12, 42
#: Anchors of a perceptually ordered, colour-blind-safe sequential scale (viridis), low → high.
SCALE = ((68, 1, 84), (59, 82, 139), (33, 145, 140), (94, 201, 98), (253, 231, 37))
UNITS = {"m1": "kg", "m2": "kg", "amplitude": "kg", "floor": "kg", "rate": "1/s"}


def colour(t: float) -> str:
    """The scale's colour at ``t`` in [0, 1] (linear between the anchors)."""
    t = min(max(float(t), 0.0), 1.0) * (len(SCALE) - 1)
    i = min(int(t), len(SCALE) - 2)
    f = t - i
    r, g, b = (round(a + (c - a) * f) for a, c in zip(SCALE[i], SCALE[i + 1], strict=True))
    return f"#{r:02x}{g:02x}{b:02x}"


def axis_label(name: str) -> str:
    unit = UNITS.get(name)
    return f"{name} ({unit})" if unit else name


def _ticks(lo: float, hi: float) -> list[float]:
    return [lo + (hi - lo) * k / 4 for k in range(5)]


def surface_map(
    x_name: str,
    y_name: str,
    xs: Sequence[float],
    ys: Sequence[float],
    mean: Sequence[Sequence[float]],
    *,
    tried: Sequence[tuple[float, float]] = (),
    best: tuple[float, float] | None = None,
    ident: str = "surface",
) -> Markup:
    """An SVG heat map of ``mean[j][i]`` (at ``xs[i]``, ``ys[j]``) with the points tried and the best.

    The cells are coloured on the viridis scale from the map's lowest to its highest
    mean (the colour bar on the right gives the numbers); tried points are white rings,
    the latest filled, and the recommendation a red cross.
    """
    grid = np.asarray(mean, dtype=np.float64)
    xs_a, ys_a = np.asarray(xs, dtype=np.float64), np.asarray(ys, dtype=np.float64)
    lo, hi = float(np.nanmin(grid)), float(np.nanmax(grid))
    span = hi - lo if hi > lo else 1.0
    x0, x1, y0, y1 = float(xs_a[0]), float(xs_a[-1]), float(ys_a[0]), float(ys_a[-1])
    pw, ph = WIDTH - LEFT - RIGHT, HEIGHT - TOP - BOTTOM

    def px(v: float) -> float:
        return LEFT + (v - x0) / (x1 - x0) * pw if x1 > x0 else LEFT + pw / 2

    def py(v: float) -> float:
        return TOP + (1 - (v - y0) / (y1 - y0)) * ph if y1 > y0 else TOP + ph / 2

    title = f"The model's mean objective over {x_name} and {y_name}, with the points tried"
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {WIDTH} {HEIGHT}" width="{WIDTH}" height="{HEIGHT}" '
        f'role="img" aria-labelledby="{ident}-title" class="surface-map" data-x="{escape(x_name)}" '
        f'data-y="{escape(y_name)}" data-points="{len(tried)}">',
        f'<title id="{ident}-title">{escape(title)}</title>',
    ]
    cw, ch = pw / len(xs_a), ph / len(ys_a)
    for j in range(len(ys_a)):
        for i in range(len(xs_a)):
            value = grid[j, i]
            fill = colour((value - lo) / span) if np.isfinite(value) else "#eeeeee"
            x = LEFT + i * cw
            y = TOP + (len(ys_a) - 1 - j) * ch
            parts.append(
                f'<rect x="{x:.1f}" y="{y:.1f}" width="{cw + 0.6:.1f}" height="{ch + 0.6:.1f}" fill="{fill}"/>'
            )
    parts.append(f'<rect x="{LEFT}" y="{TOP}" width="{pw}" height="{ph}" fill="none" stroke="#8a94a3"/>')
    for v in _ticks(x0, x1):
        parts.append(f'<text x="{px(v):.1f}" y="{TOP + ph + 14}" text-anchor="middle" font-size="10">{v:.3g}</text>')
    for v in _ticks(y0, y1):
        parts.append(f'<text x="{LEFT - 5}" y="{py(v) + 3:.1f}" text-anchor="end" font-size="10">{v:.3g}</text>')
    parts.append(
        f'<text x="{LEFT + pw / 2}" y="{HEIGHT - 8}" text-anchor="middle" font-size="11">{escape(axis_label(x_name))}</text>'
        f'<text x="12" y="{TOP + ph / 2}" text-anchor="middle" font-size="11" '
        f'transform="rotate(-90 12 {TOP + ph / 2})">{escape(axis_label(y_name))}</text>'
    )
    # colour bar
    bx = LEFT + pw + 14
    steps = 24
    for k in range(steps):
        parts.append(
            f'<rect x="{bx}" y="{TOP + ph - (k + 1) * ph / steps:.1f}" width="10" height="{ph / steps + 0.6:.1f}" '
            f'fill="{colour((k + 0.5) / steps)}"/>'
        )
    parts.append(
        f'<text x="{bx + 13}" y="{TOP + 8}" font-size="10">{hi:.2f}</text>'
        f'<text x="{bx + 13}" y="{TOP + ph}" font-size="10">{lo:.2f}</text>'
    )
    for n, (vx, vy) in enumerate(tried):
        latest = n == len(tried) - 1
        parts.append(
            f'<circle class="tried" cx="{px(vx):.1f}" cy="{py(vy):.1f}" r="{4.5 if latest else 3.5}" '
            f'fill="{"#ffffff" if latest else "none"}" stroke="#ffffff" stroke-width="1.6">'
            f"<title>trial {n + 1}: {escape(x_name)} {vx:.3g}, {escape(y_name)} {vy:.3g}</title></circle>"
        )
    if best is not None:
        cx, cy = px(best[0]), py(best[1])
        parts.append(
            f'<g class="best" stroke="#d7191c" stroke-width="2.5"><title>recommended: {escape(x_name)} {best[0]:.3g}, '
            f"{escape(y_name)} {best[1]:.3g}</title>"
            f'<line x1="{cx - 6:.1f}" y1="{cy - 6:.1f}" x2="{cx + 6:.1f}" y2="{cy + 6:.1f}"/>'
            f'<line x1="{cx - 6:.1f}" y1="{cy + 6:.1f}" x2="{cx + 6:.1f}" y2="{cy - 6:.1f}"/></g>'
        )
    parts.append("</svg>")
    return Markup("".join(parts))
