"""Post-trial prompts: order, the descending series, constant stimuli, answer checks."""

from __future__ import annotations

from dataclasses import dataclass

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.protocols import (
    CHAPTER_REFERENCES_KG,
    AnswerRejected,
    constant_stimuli_order,
    get_preset,
    next_prompt,
    required_instruments,
    series_outcome,
    trial_complete,
    validate_answer,
    weight_result,
)

from .conftest import make_protocol

REFS = [0.10, 0.09, 0.08, 0.07, 0.06, 0.05, 0.04, 0.03, 0.02, 0.01]


def constant_stimuli_protocol(repeats: int = 3):
    return make_protocol(
        instruments={
            "weight_estimation": {"method": "constant_stimuli", "references_kg": [0.02, 0.05, 0.08], "repeats": repeats}
        }
    )


def answer_all(protocol, trial_seed: int, judge) -> list[dict]:
    """Follow the prompts to the end, answering weight prompts with judge(reference_kg)."""
    answers: list[dict] = []
    while (prompt := next_prompt(protocol, answers, trial_seed=trial_seed)) is not None:
        if prompt.kind == "maneuverability":
            answer = {"kind": "maneuverability", "value": prompt.allowed[0]}
        elif prompt.kind == "performance":
            answer = {"kind": "performance", "criterion": prompt.criterion, "value": 0}
        else:
            ref = prompt.reference_kg
            answer = {"kind": "weight_judgement", "reference_kg": ref, "judgement": judge(ref)}
        validate_answer(protocol, answers, answer, trial_seed=trial_seed)
        answers.append(answer)
    return answers


# --- descending series --------------------------------------------------------------


def test_series_stops_at_same():
    out = series_outcome(REFS, ["lighter", "lighter", "same"])
    assert (out.done, out.estimate_kg, out.censored) == (True, 0.08, None)


def test_series_heavier_gives_midpoint():
    out = series_outcome(REFS, ["lighter"] * 5 + ["heavier"])
    assert out.done and out.censored is None
    assert out.estimate_kg == pytest.approx(0.055, abs=1e-12)


def test_series_heavier_than_first_is_censored_above():
    out = series_outcome(REFS, ["heavier"])
    assert (out.done, out.estimate_kg, out.censored) == (True, None, "above")


def test_series_lighter_than_all_is_censored_below():
    out = series_outcome(REFS, ["lighter"] * 10)
    assert (out.done, out.estimate_kg, out.censored) == (True, None, "below")


def test_series_in_progress_and_sorted():
    out = series_outcome(list(reversed(REFS)), ["lighter", "lighter"])
    assert (out.done, out.estimate_kg, out.next_reference_kg) == (False, None, 0.08)
    assert series_outcome(REFS, []).next_reference_kg == 0.10


@pytest.mark.parametrize("judgements", [["lighter", "same", "lighter"], ["maybe"], ["lighter"] * 11])
def test_series_rejects_bad_judgements(judgements):
    with pytest.raises(ValueError):
        series_outcome(REFS, judgements)


@settings(deadline=None)
@given(st.integers(min_value=0, max_value=10), st.sampled_from(["same", "heavier"]))
def test_series_stops_exactly_once(stop_at, final):
    judgements = ["lighter"] * stop_at + ([final] if stop_at < 10 else [])
    out = series_outcome(REFS, judgements)
    assert out.done and out.steps == len(judgements)
    if out.estimate_kg is not None:
        assert 0.01 <= out.estimate_kg <= 0.10


# --- constant stimuli ---------------------------------------------------------------


@settings(deadline=None)
@given(seed=st.integers(min_value=0, max_value=2**63 - 1), repeats=st.integers(min_value=1, max_value=5))
def test_constant_stimuli_order_seeded_and_complete(seed, repeats):
    refs = [0.02, 0.05, 0.08]
    order = constant_stimuli_order(refs, repeats, seed)
    assert order == constant_stimuli_order(refs, repeats, seed)
    assert sorted(order) == sorted(refs * repeats)


def test_constant_stimuli_order_varies_with_seed():
    orders = {tuple(constant_stimuli_order([0.02, 0.05, 0.08], 3, seed)) for seed in range(30)}
    assert len(orders) > 20


def test_constant_stimuli_prompts_follow_the_trial_order():
    p = constant_stimuli_protocol()
    answers = answer_all(p, 42, lambda ref: "heavier" if ref < 0.05 else "lighter")
    assert [a["reference_kg"] for a in answers] == constant_stimuli_order([0.02, 0.05, 0.08], 3, 42)
    result = weight_result(p, answers, trial_seed=42)
    assert result.done and result.heavier_counts == {0.02: (3, 3), 0.05: (0, 3), 0.08: (0, 3)}


def test_constant_stimuli_rejects_same():
    p = constant_stimuli_protocol()
    ref = next_prompt(p, [], trial_seed=1).reference_kg
    with pytest.raises(AnswerRejected) as info:
        validate_answer(p, [], {"kind": "weight_judgement", "reference_kg": ref, "judgement": "same"}, trial_seed=1)
    assert info.value.field == "judgement" and "forced choice" in info.value.rule


# --- prompt order ---------------------------------------------------------------------


def test_exp1_prompt_sequence():
    p = get_preset("rahman2011-exp1")
    assert required_instruments(p) == ("maneuverability", "weight_estimation")
    first = next_prompt(p, [], trial_seed=0)
    assert first.kind == "maneuverability"
    assert first.allowed == (2, 1, 0, -1, -2)
    assert [c.label for c in first.choices][0] == "+2 very easy & comfortable"
    answers = [{"kind": "maneuverability", "value": 2}]
    prompt = next_prompt(p, answers, trial_seed=0)
    assert (prompt.kind, prompt.reference_kg, prompt.reference_label) == ("weight_judgement", 0.10, "A")
    assert prompt.question == "Is the box heavier than, the same as, or lighter than this reference?"
    assert prompt.allowed == ("heavier", "same", "lighter")
    assert "reference_kg" not in prompt.for_subject()
    answers += [{"kind": "weight_judgement", "reference_kg": r, "judgement": "lighter"} for r in REFS[:4]]
    assert next_prompt(p, answers, trial_seed=0).reference_label == "E"
    answers.append({"kind": "weight_judgement", "reference_label": "E", "judgement": "same"})
    assert next_prompt(p, answers, trial_seed=0) is None
    assert trial_complete(p, answers, trial_seed=0)
    result = weight_result(p, answers, trial_seed=0)
    assert (result.source, result.estimate_kg, result.censored) == ("series", 0.06, None)


def test_exp2_prompt_sequence():
    p = get_preset("rahman2011-exp2")
    assert required_instruments(p) == ("performance", "weight_estimation")
    answers = answer_all(p, 0, lambda ref: "lighter")
    kinds = [a.get("criterion") or a["kind"] for a in answers]
    assert kinds[:6] == ["motion", "mobility", "stability", "safety", "naturalness", "ease_of_use"]
    assert kinds[6:] == ["weight_judgement"] * 10
    assert weight_result(p, answers, trial_seed=0).censored == "below"
    prompt = next_prompt(p, [], trial_seed=0)
    assert prompt.allowed == (3, 2, 1, 0, -1, -2, -3)
    assert prompt.choices[0].label == "+3 best" and prompt.choices[-1].label == "-3 worst"


def test_ratings_in_any_order_and_next_prompt_fills_gaps():
    p = get_preset("rahman2011-exp2")
    answers = [{"kind": "performance", "criterion": "safety", "value": 3}]
    validate_answer(p, answers, {"kind": "performance", "criterion": "ease_of_use", "value": -3}, trial_seed=0)
    assert next_prompt(p, answers, trial_seed=0).criterion == "motion"


def test_references_labelled_in_protocol_order():
    p = make_protocol(instruments={"weight_estimation": {"references_kg": [0.03, 0.09, 0.06]}})
    prompt = next_prompt(p, [], trial_seed=0)
    assert (prompt.reference_kg, prompt.reference_label) == (0.09, "B")


def test_direct_estimate_completes_weight_instrument():
    p = get_preset("rahman2011-exp1")
    answers = [
        {"kind": "maneuverability", "value": 1},
        {"kind": "weight_judgement", "reference_kg": 0.10, "judgement": "lighter"},
        {"kind": "weight_estimate", "value_kg": 0.03},
    ]
    assert trial_complete(p, answers, trial_seed=0)
    assert weight_result(p, answers, trial_seed=0).source == "direct"


def test_no_instruments_is_complete_at_once():
    p = make_protocol()
    assert required_instruments(p) == ()
    assert next_prompt(p, [], trial_seed=0) is None


@dataclass
class ManeuverabilityBody:
    kind: str
    value: int


def test_answers_may_be_objects():
    p = get_preset("rahman2011-exp1")
    assert next_prompt(p, [ManeuverabilityBody("maneuverability", -2)], trial_seed=0).kind == "weight_judgement"


# --- rejections -------------------------------------------------------------------------

EXP1_AFTER_RATING = [{"kind": "maneuverability", "value": 0}]


@pytest.mark.parametrize(
    ("preset", "so_far", "answer", "field", "rule"),
    [
        ("rahman2011-exp1", [], {"kind": "rating", "value": 1}, "kind", "must be one of"),
        ("rahman2011-exp1", [], {"kind": "maneuverability", "value": 3}, "value", "from -2 to 2"),
        ("rahman2011-exp1", [], {"kind": "maneuverability", "value": 1.5}, "value", "integer"),
        ("rahman2011-exp1", [], {"kind": "maneuverability", "value": True}, "value", "integer"),
        ("rahman2011-exp1", EXP1_AFTER_RATING, {"kind": "maneuverability", "value": 1}, "kind", "already answered"),
        ("rahman2011-exp1", [], {"kind": "performance", "criterion": "safety", "value": 1}, "kind", "not enabled"),
        ("rahman2011-exp2", [], {"kind": "maneuverability", "value": 1}, "kind", "not enabled"),
        (
            "rahman2011-exp2",
            [],
            {"kind": "performance", "criterion": "comfort", "value": 1},
            "criterion",
            "must be one of",
        ),
        ("rahman2011-exp2", [], {"kind": "performance", "criterion": "safety", "value": -4}, "value", "from -3 to 3"),
        (
            "rahman2011-exp2",
            [{"kind": "performance", "criterion": "safety", "value": 1}],
            {"kind": "performance", "criterion": "safety", "value": 2},
            "criterion",
            "already answered",
        ),
        (
            "rahman2011-exp1",
            EXP1_AFTER_RATING,
            {"kind": "weight_judgement", "reference_kg": 0.05, "judgement": "lighter"},
            "reference_kg",
            "current reference (label A)",
        ),
        (
            "rahman2011-exp1",
            EXP1_AFTER_RATING,
            {"kind": "weight_judgement", "reference_label": "C", "judgement": "lighter"},
            "reference_label",
            "label A",
        ),
        (
            "rahman2011-exp1",
            EXP1_AFTER_RATING,
            {"kind": "weight_judgement", "judgement": "lighter"},
            "reference_kg",
            "is required",
        ),
        (
            "rahman2011-exp1",
            EXP1_AFTER_RATING,
            {"kind": "weight_judgement", "reference_kg": 0.10, "judgement": "equal"},
            "judgement",
            "'heavier', 'same' or 'lighter'",
        ),
        (
            "rahman2011-exp1",
            [{"kind": "weight_judgement", "reference_kg": 0.10, "judgement": "same"}],
            {"kind": "weight_judgement", "reference_kg": 0.09, "judgement": "lighter"},
            "kind",
            "already complete",
        ),
        ("rahman2011-exp1", [], {"kind": "weight_estimate", "value_kg": 0}, "value_kg", "> 0"),
        ("rahman2011-exp1", [], {"kind": "weight_estimate", "value_kg": "heavy"}, "value_kg", "> 0"),
    ],
)
def test_validate_answer_rejections(preset, so_far, answer, field, rule):
    p = get_preset(preset)
    with pytest.raises(AnswerRejected) as info:
        validate_answer(p, so_far, answer, trial_seed=0)
    assert info.value.field == field
    assert rule in info.value.rule
    assert str(info.value).startswith(f"{field}: ")


def test_weight_answer_rejected_when_not_enabled():
    p = make_protocol(instruments={"maneuverability": True})
    with pytest.raises(AnswerRejected, match="weight estimation is not enabled"):
        validate_answer(p, [], {"kind": "weight_estimate", "value_kg": 0.05}, trial_seed=0)


def test_invalid_history_is_reported_with_its_position():
    p = get_preset("rahman2011-exp1")
    with pytest.raises(AnswerRejected, match=r"answer 1 of the trial so far"):
        next_prompt(p, [{"kind": "maneuverability", "value": 1}, {"kind": "maneuverability", "value": 1}], trial_seed=0)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(min_value=0, max_value=2**63 - 1), threshold=st.sampled_from(CHAPTER_REFERENCES_KG))
def test_following_prompts_always_terminates(seed, threshold):
    p = get_preset("rahman2011-exp1")
    answers = answer_all(p, seed, lambda ref: "lighter" if ref > threshold else "same")
    assert trial_complete(p, answers, trial_seed=seed)
    assert weight_result(p, answers, trial_seed=seed).estimate_kg == threshold
