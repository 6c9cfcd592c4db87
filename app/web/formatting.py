"""How numbers read on every page: scale values, weights and statistics, one rule each.

The tablet's script applies the same rules (static/js/format.js); tests/web/test_formatting.py
holds the two to each other.
"""

from __future__ import annotations

import math
from typing import Any

MINUS = "\u2212"  # a typographic minus: as wide as the plus, never read as a hyphen
MISSING = "–"


def _finite(value: Any) -> bool:
    return value is not None and not isinstance(value, bool) and math.isfinite(float(value))


def scale_value(value: Any) -> str:
    """A rating-scale point as the subject saw it: ``+2``, ``0``, ``−1``."""
    if not _finite(value):
        return MISSING
    v = int(round(float(value)))
    if v > 0:
        return f"+{v}"
    if v < 0:
        return f"{MINUS}{-v}"
    return "0"


def kg(value: Any) -> str:
    """A mass in kg without its unit: two decimals, three when the gram needs them (``0.10``, ``0.025``)."""
    if not _finite(value):
        return MISSING
    x = float(value)
    text = f"{x:.2f}" if math.isclose(x, round(x, 2), rel_tol=0.0, abs_tol=1e-9) else f"{x:.3f}"
    return text.replace("-", MINUS)


def weight(value: Any) -> str:
    """A mass with its unit: ``0.10 kg``."""
    text = kg(value)
    return text if text == MISSING else f"{text} kg"


def significant(value: Any, digits: int = 3) -> str:
    """At least ``digits`` significant digits in plain notation (``0.000123``, ``63.1``,
    ``1523``); scientific only beyond what a table column holds (|x| < 1e-6 or ≥ 1e9)."""
    if not _finite(value):
        return MISSING
    x = float(value)
    if x == 0:
        return "0"
    magnitude = math.floor(math.log10(abs(x)))
    if magnitude < -6 or magnitude >= 9:
        text = f"{x:.{digits - 1}e}"
    else:
        text = f"{x:.{max(0, digits - 1 - magnitude)}f}"
    return text.replace("-", MINUS)


FILTERS = {"scale_value": scale_value, "kg": kg, "weight": weight, "significant": significant}
