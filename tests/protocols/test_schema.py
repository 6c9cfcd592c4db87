"""Protocol schema: validation names the field and the rule; JSON round trip."""

from __future__ import annotations

import json

import pytest
from pydantic import ValidationError

from app.protocols import Protocol, get_preset, validation_problems

BOX = {"name": "large", "length_cm": 16, "width_cm": 6, "height_cm": 5}
BASE = {"mass_conditions": [{"kind": "constant", "m1": 0.5, "m2": 0.03}], "box_sizes": [BOX]}


def problems(data: dict) -> tuple[list[tuple], list[str]]:
    """The pydantic error locations and the ``field rule`` texts of an invalid document."""
    with pytest.raises(ValidationError) as info:
        Protocol.model_validate(data)
    locs = [tuple(e["loc"]) for e in info.value.errors()]
    texts = [str(p) for p in validation_problems(info.value)] + [e["msg"] for e in info.value.errors()]
    return locs, texts


def with_(**changes) -> dict:
    data = json.loads(json.dumps(BASE))
    data.update(changes)
    return data


def assert_problem(data: dict, loc_tail: tuple, text: str) -> None:
    locs, texts = problems(data)
    assert any(loc[-len(loc_tail) :] == loc_tail for loc in locs), locs
    assert any(text in t for t in texts), texts


def test_minimal_protocol_defaults():
    p = Protocol.model_validate(BASE)
    assert p.schema_version == 1
    assert p.repetitions == 1
    assert p.trial_duration_s == 5.0
    assert p.order.method == "random"
    assert p.instruments.maneuverability is False
    assert p.conditions()[0].key == "m1=0.5|m2=0.03|size=large"


def test_bare_mass_set_is_the_constant_law():
    p = Protocol.model_validate(with_(mass_conditions=[{"m1": 1.0, "m2": 0.06}]))
    assert p.mass_conditions[0].kind == "constant"


@pytest.mark.parametrize(
    ("changes", "loc_tail", "text"),
    [
        (
            {"mass_conditions": [{"kind": "constant", "m1": 0, "m2": 0.03}]},
            ("m1",),
            "mass_conditions[0].m1 must be > 0",
        ),
        ({"mass_conditions": [{"kind": "constant", "m1": 1, "m2": -1}]}, ("m2",), "m2 must be > 0"),
        ({"mass_conditions": []}, ("mass_conditions",), "mass_conditions must have at least 1 item"),
        ({"box_sizes": []}, ("box_sizes",), "box_sizes must have at least 1 item"),
        ({"box_sizes": [{**BOX, "width_cm": 0}]}, ("width_cm",), "box_sizes[0].width_cm must be > 0"),
        ({"box_sizes": [{**BOX, "name": "a|b"}]}, ("name",), "box_sizes[0].name must match"),
        ({"box_sizes": [BOX, BOX]}, ("box_sizes",), "box size names must be unique (repeated: large)"),
        (
            {"mass_conditions": [{"m1": 1, "m2": 0.03}, {"m1": 1.0, "m2": 0.03}]},
            ("mass_conditions",),
            "mass condition names must be unique",
        ),
        (
            {"mass_conditions": [{"kind": "linear", "m1": 1, "m2": 0.03}]},
            ("mass_conditions", 0),
            "kind must be 'constant' or 'exponential'",
        ),
        (
            {"mass_conditions": [{"kind": "exponential", "final": 0.5, "amplitude": 6, "rate": 0}]},
            ("rate",),
            "rate must be > 0",
        ),
        ({"repetitions": 0}, ("repetitions",), "repetitions must be >= 1"),
        ({"trial_duration_s": 0}, ("trial_duration_s",), "trial_duration_s must be > 0"),
        ({"trial_duration_s": 600}, ("trial_duration_s",), "trial_duration_s must be <= 120"),
        ({"rig": {"servo_tau": 0}}, ("servo_tau",), "rig.servo_tau must be > 0"),
        ({"rig": {"mu": -0.1}}, ("mu",), "rig.mu must be >= 0"),
        ({"rig": {"gian": 1}}, ("gian",), "rig.gian is not a field"),
        ({"order": {"method": "shuffle"}}, ("method",), "Input should be 'random'"),
        ({"order": {"method": "blocked"}}, ("block_by",), "block_by is required with method 'blocked'"),
        ({"order": {"method": "random", "block_by": "size"}}, ("block_by",), "block_by applies only to method"),
        ({"order": {"seed": -1}}, ("seed",), "order.seed must be >= 0"),
        ({"order": {"max_run_same_size": 0}}, ("max_run_same_size",), "max_run_same_size must be >= 1"),
        (
            {"repetitions": 3, "order": {"max_run_same_size": 2}},
            ("order",),
            "max_run_same_size=2 cannot be met",
        ),
        (
            {"instruments": {"weight_estimation": {"references_kg": [0.1, 0.05, 0.1]}}},
            ("references_kg",),
            "references_kg must be distinct",
        ),
        (
            {"instruments": {"weight_estimation": {"references_kg": [0.1, 0]}}},
            ("references_kg", 1),
            "must be > 0",
        ),
        (
            {"instruments": {"weight_estimation": {"references_kg": [0.1], "repeats": 3}}},
            ("repeats",),
            "repeats must be 1 with method 'descending_series'",
        ),
        (
            {"instruments": {"performance": {"criteria": ["safety", "safety"]}}},
            ("criteria",),
            "criteria must be unique",
        ),
        ({"instruments": {"performance": {"criteria": []}}}, ("criteria",), "must have at least 1 item"),
        ({"schema_version": 2}, ("schema_version",), "Input should be 1"),
    ],
)
def test_validation_names_field_and_rule(changes, loc_tail, text):
    assert_problem(with_(**changes), loc_tail, text)


def test_run_limit_of_fixed_order_is_checked_at_validation():
    # Two masses × one size: the fixed order has a run of 2.
    data = with_(
        mass_conditions=[{"m1": 0.5, "m2": 0.03}, {"m1": 1.0, "m2": 0.03}],
        order={"method": "fixed", "max_run_same_size": 1},
    )
    assert_problem(data, ("order",), "the fixed order has 2 consecutive trials with size 'large'")


def test_json_round_trip_identical():
    for name in ("rahman2011-exp1", "rahman2011-exp2"):
        p = get_preset(name, seed=12345)
        text = p.to_json()
        again = Protocol.from_json(text)
        assert again == p
        assert again.to_json() == text
        assert Protocol.from_json(p.to_json(indent=2)) == p
        assert again.sha256() == p.sha256()


def test_canonical_json_is_sorted_and_independent_of_input_order():
    p = get_preset("rahman2011-exp2")
    data = json.loads(p.to_json())
    reordered = json.dumps(dict(reversed(list(data.items()))))
    assert Protocol.from_json(reordered).to_json() == p.to_json()
    assert list(data) == sorted(data)


def test_condition_keys_and_fields():
    p = get_preset("rahman2011-exp2")
    c = p.conditions()[5]
    assert c.key == "law=2.a|size=small"
    assert (c.mass_law, c.m1_kg, c.m2_kg, c.size, c.index) == ("exponential", 1.0, 0.03, "small", 5)
    d = c.to_dict()
    assert d["mass"]["amplitude"] == 6.0 and d["box"]["length_cm"] == 8.6
    json.dumps(d)
    assert p.condition(c.key) == c


def test_unlabelled_exponential_law_gets_a_canonical_key():
    p = Protocol.model_validate(
        with_(mass_conditions=[{"kind": "exponential", "final": 0.5, "amplitude": 6, "rate": 6}])
    )
    assert p.conditions()[0].key == ("law=exp(final=0.5,amplitude=6.0,rate=6.0,threshold=0.01)|m2=0.03|size=large")


def test_protocol_is_immutable_and_with_seed_validates():
    p = Protocol.model_validate(BASE)
    with pytest.raises(ValidationError):
        p.repetitions = 3  # type: ignore[misc]
    assert p.with_seed(99).order.seed == 99
    with pytest.raises(ValidationError):
        p.with_seed(-5)


def test_rig_overrides():
    p = Protocol.model_validate(with_(rig={"gain": 40, "dt": 0.0005}))
    assert p.rig.overrides() == {"gain": 40.0, "dt": 0.0005}


def test_docs_example_is_a_valid_protocol():
    from pathlib import Path

    text = (Path(__file__).parents[2] / "docs" / "protocols.md").read_text(encoding="utf-8")
    example = text.split("```json", 1)[1].split("```", 1)[0]
    p = Protocol.from_json(example)
    assert p.model_dump(exclude={"description"}) == get_preset("rahman2011-exp2", seed=20110101).model_dump(
        exclude={"description"}
    )
