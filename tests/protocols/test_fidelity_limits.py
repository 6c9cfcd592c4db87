"""The protocol's stimulus-fidelity thresholds: the estimator's defaults, left out of the JSON while default."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from app.protocols import FidelityLimits, Protocol, get_preset
from sim_backend.fidelity import FidelityThresholds


def test_the_defaults_are_the_estimators():
    assert FidelityThresholds(**FidelityLimits().model_dump()) == FidelityThresholds()


def test_default_thresholds_keep_every_protocols_hash():
    preset = get_preset("rahman2011-exp1")
    doc = preset.model_dump(mode="json")
    assert "fidelity" not in doc
    explicit = Protocol.model_validate({**doc, "fidelity": FidelityLimits().model_dump()})
    assert explicit.sha256() == preset.sha256()


def test_thresholds_set_are_kept_and_hashed():
    preset = get_preset("rahman2011-exp1")
    tight = Protocol.model_validate({**preset.model_dump(mode="json"), "fidelity": {"latency_ms": 10}})
    assert tight.fidelity.latency_ms == 10 and tight.fidelity.m1_rel == FidelityThresholds().m1_rel
    assert tight.model_dump(mode="json")["fidelity"]["latency_ms"] == 10
    assert tight.sha256() != preset.sha256()
    assert Protocol.from_json(tight.to_json()) == tight


@pytest.mark.parametrize(
    ("section", "field"),
    [({"m1_rel": 0}, "m1_rel"), ({"late_samples": -1}, "late_samples"), ({"latency": 5}, "latency")],
)
def test_a_bad_threshold_names_its_field(section, field):
    doc = get_preset("rahman2011-exp1").model_dump(mode="json")
    with pytest.raises(ValidationError) as info:
        Protocol.model_validate({**doc, "fidelity": section})
    assert [e["loc"] for e in info.value.errors()] == [("fidelity", field)]
