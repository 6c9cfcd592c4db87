"""Power curves drawn on the server as SVG: power against N, one chart per measure, 0.8 marked."""

from __future__ import annotations

from typing import Any

from markupsafe import Markup, escape

#: Colour-blind-safe line colours (Okabe & Ito 2008), cycled over a chart's tests.
COLOURS = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#000000", "#F0E442")
DASHES = ("", "6 3", "2 3")
TARGET_POWER = 0.8
WIDTH, HEIGHT = 460, 260
LEFT, RIGHT, TOP, BOTTOM = 48, 12, 14, 40


def _charts(result: dict[str, Any]) -> list[tuple[str, list[dict[str, Any]]]]:
    groups: dict[str, list[dict[str, Any]]] = {}
    for test in result.get("tests", []):
        title = test["name"].split(":")[0] + (" — paired t" if test.get("kind") == "paired" else "")
        groups.setdefault(title, []).append(test)
    return list(groups.items())


def power_curves(result: dict[str, Any]) -> list[Markup]:
    """One ``<figure>`` per measure (and per kind of test), each an SVG of power vs N with a legend."""
    sizes = list(result.get("subjects") or [])
    if not sizes:
        return []
    lo, hi = min(sizes), max(sizes)
    span = max(hi - lo, 1)
    pw, ph = WIDTH - LEFT - RIGHT, HEIGHT - TOP - BOTTOM

    def x(n: float) -> float:
        return LEFT + (n - lo) / span * pw if hi > lo else LEFT + pw / 2

    def y(p: float) -> float:
        return TOP + (1 - p) * ph

    figures = []
    for index, (title, tests) in enumerate(_charts(result)):
        parts = [
            f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {WIDTH} {HEIGHT}" width="{WIDTH}" '
            f'height="{HEIGHT}" role="img" aria-labelledby="power-chart-{index}-title" class="power-chart">',
            f'<title id="power-chart-{index}-title">{escape(title)}: power against the number of subjects</title>',
            f'<rect x="{LEFT}" y="{TOP}" width="{pw}" height="{ph}" fill="#fff" stroke="#c9d1dc"/>',
        ]
        for p in (0.0, 0.2, 0.4, 0.6, 0.8, 1.0):
            parts.append(
                f'<line x1="{LEFT}" x2="{LEFT + pw}" y1="{y(p):.1f}" y2="{y(p):.1f}" stroke="#eef1f5"/>'
                f'<text x="{LEFT - 6}" y="{y(p) + 4:.1f}" text-anchor="end" font-size="11">{p:.1f}</text>'
            )
        parts.append(
            f'<line class="target" x1="{LEFT}" x2="{LEFT + pw}" y1="{y(TARGET_POWER):.1f}" y2="{y(TARGET_POWER):.1f}" '
            f'stroke="#b00020" stroke-dasharray="5 4" stroke-width="1.5"/>'
            f'<text x="{LEFT + pw - 4}" y="{y(TARGET_POWER) - 4:.1f}" text-anchor="end" font-size="11" '
            f'fill="#b00020">power 0.8</text>'
        )
        for n in sizes:
            parts.append(f'<text x="{x(n):.1f}" y="{TOP + ph + 16}" text-anchor="middle" font-size="11">{n}</text>')
        parts.append(
            f'<text x="{LEFT + pw / 2}" y="{HEIGHT - 6}" text-anchor="middle" font-size="12">subjects (N)</text>'
            f'<text x="12" y="{TOP + ph / 2}" text-anchor="middle" font-size="12" '
            f'transform="rotate(-90 12 {TOP + ph / 2})">power</text>'
        )
        legend = []
        for k, test in enumerate(tests):
            colour, dash = COLOURS[k % len(COLOURS)], DASHES[(k // len(COLOURS)) % len(DASHES)]
            points = [(x(b["n"]), y(b["power"])) for b in test["by_n"] if b.get("power") is not None]
            if points:
                path = " ".join(f"{px:.1f},{py:.1f}" for px, py in points)
                dash_attr = f' stroke-dasharray="{dash}"' if dash else ""
                parts.append(
                    f'<polyline fill="none" stroke="{colour}" stroke-width="2"{dash_attr} points="{path}">'
                    f"<title>{escape(test['effect'])}</title></polyline>"
                )
                parts.extend(f'<circle cx="{px:.1f}" cy="{py:.1f}" r="2.5" fill="{colour}"/>' for px, py in points)
            dash_attr = f' stroke-dasharray="{dash}"' if dash else ""
            legend.append(
                f'<li><svg class="swatch" width="26" height="8" aria-hidden="true"><line x1="0" x2="26" y1="4" y2="4" '
                f'stroke="{colour}" stroke-width="3"{dash_attr}/></svg>{escape(test["effect"])}</li>'
            )
        parts.append("</svg>")
        figures.append(
            Markup(
                f'<figure class="power-figure"><figcaption>{escape(title)}</figcaption>{"".join(parts)}'
                f'<ul class="power-legend">{"".join(legend)}</ul></figure>'
            )
        )
    return figures
