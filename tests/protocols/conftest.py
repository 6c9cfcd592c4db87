"""Protocol factories shared by the protocols tests."""

from __future__ import annotations

from typing import Any

import pytest

from app.protocols import Protocol


def make_protocol(
    *,
    masses: int = 2,
    sizes: int = 3,
    repetitions: int = 1,
    order: dict[str, Any] | None = None,
    instruments: dict[str, Any] | None = None,
) -> Protocol:
    """A small valid protocol: ``masses`` constant mass sets × ``sizes`` boxes."""
    return Protocol.model_validate(
        {
            "mass_conditions": [{"kind": "constant", "m1": 0.5 + 0.5 * i, "m2": 0.03} for i in range(masses)],
            "box_sizes": [
                {"name": f"box{j}", "length_cm": 8.0 + 4 * j, "width_cm": 6.0, "height_cm": 5.0} for j in range(sizes)
            ],
            "repetitions": repetitions,
            "order": order or {"method": "random"},
            "instruments": instruments or {},
        }
    )


@pytest.fixture
def protocol_factory():
    """The :func:`make_protocol` factory."""
    return make_protocol
