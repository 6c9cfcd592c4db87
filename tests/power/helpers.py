"""Small protocols for power tests: a few conditions, so a study takes milliseconds."""

from __future__ import annotations

from app.protocols import Protocol, get_preset


def law_protocol(**overrides) -> Protocol:
    """Experiment 2's two exponential laws × two boxes, with the descending series."""
    doc = get_preset("rahman2011-exp2", seed=11).model_dump(mode="json")
    doc["box_sizes"] = doc["box_sizes"][:2]
    doc.update(overrides)
    return Protocol.model_validate(doc)


def set_protocol(**overrides) -> Protocol:
    """Two mass sets of different m2 × three boxes, with the descending series."""
    doc = get_preset("rahman2011-exp1", seed=5).model_dump(mode="json")
    doc["mass_conditions"] = [{"kind": "constant", "m1": 1.0, "m2": 0.06}, {"kind": "constant", "m1": 1.0, "m2": 0.09}]
    doc.update(overrides)
    return Protocol.model_validate(doc)
