"""Error locations name the document's fields, never a discriminated union's tag."""

from __future__ import annotations

import pytest

from app.validation import field_path


@pytest.mark.parametrize(
    ("loc", "path"),
    [
        (("body", "protocol", "mass_conditions", 0, "constant", "m1"), "protocol.mass_conditions[0].m1"),
        (("body", "maneuverability", "value"), "value"),
        # a field named like a union tag is still a field
        (("body", "protocol", "instruments", "performance", "criteria"), "protocol.instruments.performance.criteria"),
        (("body", "instruments", "maneuverability"), "instruments.maneuverability"),
    ],
)
def test_field_path(loc, path):
    assert field_path(loc) == path
