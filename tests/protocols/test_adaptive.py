"""Adaptive instruments: schema rules, the mapping onto app.procedures, per-condition replay, prompts."""

from __future__ import annotations

import json
from collections import Counter

import pytest
from pydantic import TypeAdapter, ValidationError

from app.procedures import InterleavedParams, LimitsParams, QuestParams, StaircaseParams, replay
from app.protocols import (
    AdaptiveStimulus,
    AnswerRejected,
    ConstantMass,
    ExponentialMass,
    Protocol,
    ProtocolError,
    adaptive_run,
    build_schedule,
    comparison_mass,
    derive_adaptive_seed,
    get_preset,
    next_prompt,
    procedure_answer,
    rendered_lifts,
    required_instruments,
    trial_complete,
    validate_answer,
    validation_problems,
)
from app.responses.schemas import Answer
from sim_backend.observer import PsychometricObserver

BOX = {"name": "large", "length_cm": 16, "width_cm": 6, "height_cm": 5}
RENDERED = {"kind": "rendered", "min_kg": 0.001, "max_kg": 0.1, "m1": 0.5}
REFERENCE = {"kind": "reference", "references_kg": [0.005, 0.01, 0.015, 0.02, 0.025]}
QUEST_GRIDS = {
    "pse": {"min_kg": 0.002, "max_kg": 0.05, "points": 21},
    "jnd": {"min_kg": 0.0005, "max_kg": 0.01, "points": 6},
}

# Canonical hashes of the chapter's presets as they were before the adaptive instruments
# existed: an unused adaptive field must not change a protocol's text or hash.
GOLDEN_PRESET_SHA256 = {
    "rahman2011-exp1": "3762332c6f958c7a17c219ef9520244a926862805ff99d086d0ea22b5124d9fa",
    "rahman2011-exp2": "25c3645e7d5cc2b18c8aef292fa71317f031827fcf3d03b6c3d767e529234cb5",
}


def track(name="p75", **changes):
    out = {"name": name, "start_kg": 0.02, "step_up": 0.3, "step_down": 0.1}
    out.update(changes)
    return out


def staircase(comparison=None, scale="log", tracks=None):
    return {"comparison": comparison or RENDERED, "scale": scale, "tracks": tracks or [track()]}


def protocol(instruments, masses=None, **changes) -> Protocol:
    data = {
        "mass_conditions": masses or [{"m1": 0.5, "m2": 0.03}],
        "box_sizes": [BOX],
        "instruments": instruments,
        **changes,
    }
    return Protocol.model_validate(data)


def problems(instruments, **changes) -> list[str]:
    with pytest.raises(ValidationError) as info:
        protocol(instruments, **changes)
    return [str(p) for p in validation_problems(info.value)]


# --- schema ----------------------------------------------------------------------------


def test_existing_presets_keep_their_canonical_text_and_hash():
    for name, digest in GOLDEN_PRESET_SHA256.items():
        p = get_preset(name)
        assert p.sha256() == digest
        assert not set(json.loads(p.to_json())["instruments"]) & {"staircase", "quest", "method_of_limits"}
        assert Protocol.from_json(p.to_json()) == p


@pytest.mark.parametrize(
    ("instruments", "changes", "text"),
    [
        # every number has a physical range
        (
            {"staircase": staircase(tracks=[track(step_up=1e308)])},
            {},
            "instruments.staircase.tracks[0].step_up must be <= 100",
        ),
        (
            {"staircase": staircase(tracks=[track(step_down=0)])},
            {},
            "instruments.staircase.tracks[0].step_down must be > 0",
        ),
        (
            {"staircase": staircase(tracks=[track(step_up=2.5)])},
            {},
            "tracks[0].step_up must be <= 2 (natural-log units",
        ),
        ({"staircase": staircase(tracks=[track(start_kg=-0.01)])}, {}, "tracks[0].start_kg must be > 0"),
        (
            {"staircase": staircase(tracks=[track(start_kg=0.5)])},
            {},
            "tracks[0].start_kg must lie within the comparison's levels (0.001 to 0.1 kg)",
        ),
        (
            {"staircase": staircase(scale="linear", tracks=[track()])},
            {},
            "tracks[0].step_up must be <= 0.099 kg (max_kg - min_kg)",
        ),
        ({"staircase": staircase(tracks=[track(n_down=9)])}, {}, "tracks[0].n_down must be <= 5"),
        ({"staircase": staircase(tracks=[track(max_trials=10_000)])}, {}, "tracks[0].max_trials must be <= 500"),
        (
            {"staircase": staircase(tracks=[track(step_changes=[{"reversals": 4, "factor": 1e9}])])},
            {},
            "tracks[0].step_changes[0].factor must be <= 1",
        ),
        (
            {
                "staircase": staircase(
                    tracks=[track(step_changes=[{"reversals": 4, "factor": 0.5}, {"reversals": 2, "factor": 0.25}])]
                )
            },
            {},
            "tracks[0].step_changes must be in strictly increasing order of reversals",
        ),
        (
            {"staircase": staircase(tracks=[track(max_reversals=6, threshold_reversals=8)])},
            {},
            "tracks[0].threshold_reversals must be <= max_reversals (6)",
        ),
        ({"staircase": staircase(tracks=[track(), track()])}, {}, "tracks must have unique names (repeated: p75)"),
        ({"staircase": staircase(tracks=[track(name="a|b")])}, {}, "tracks[0].name must match"),
        # the comparison
        (
            {
                "staircase": staircase(
                    {"kind": "reference", "references_kg": [0.01, -0.02]}, "linear", [track(step_up=1, step_down=1)]
                )
            },
            {},
            "comparison.references_kg[1] must be > 0",
        ),
        (
            {
                "staircase": staircase(
                    {"kind": "reference", "references_kg": [0.01, 0.01]}, "linear", [track(step_up=1, step_down=1)]
                )
            },
            {},
            "references_kg must be distinct (0.01 kg is repeated)",
        ),
        (
            {"staircase": staircase({"kind": "reference"}, "linear")},
            {},
            "comparison.references_kg is required with kind 'reference'",
        ),
        (
            {"staircase": staircase({"kind": "reference", "references_kg": [0.01, 0.02], "m1": 0.5}, "linear")},
            {},
            "comparison.m1 applies to kind 'rendered'",
        ),
        (
            {"staircase": staircase({"kind": "rendered", "min_kg": 0.001})},
            {},
            "comparison.max_kg is required with kind 'rendered'",
        ),
        (
            {"staircase": staircase({"kind": "rendered", "min_kg": 0.02, "max_kg": 0.01})},
            {},
            "comparison.max_kg must be > min_kg (0.02 kg)",
        ),
        ({"staircase": staircase({**RENDERED, "max_kg": 1e308})}, {}, "comparison.max_kg must be <= 100"),
        ({"staircase": staircase({**RENDERED, "m1": -1})}, {}, "comparison.m1 must be 'standard' or a mass in kg"),
        (
            {"staircase": staircase({**RENDERED, "levels_kg": [0.01, 0.02]})},
            {},
            "comparison.min_kg must be null when levels_kg is given",
        ),
        ({"staircase": staircase({"kind": "pushed"})}, {}, "comparison.kind must be one of"),
        # lists: steps are positions
        (
            {"staircase": staircase(REFERENCE, "linear", [track(step_up=1.5, step_down=1)])},
            {},
            "tracks[0].step_up must be a whole number of list positions",
        ),
        (
            {"staircase": staircase(REFERENCE, "linear", [track(step_up=5, step_down=1)])},
            {},
            "tracks[0].step_up must be <= 4 (list positions",
        ),
        (
            {"staircase": staircase(REFERENCE, "log", [track(step_up=1, step_down=1)])},
            {},
            "staircase.scale must be 'linear' when the comparison lists its levels",
        ),
        # one weight instrument; two lifts are not rated
        (
            {"staircase": staircase(), "quest": {"comparison": RENDERED, **QUEST_GRIDS}},
            {},
            "instruments.quest must be null when staircase is set",
        ),
        (
            {"staircase": staircase(), "weight_estimation": {"references_kg": [0.1]}},
            {},
            "instruments.weight_estimation must be null with staircase",
        ),
        ({"staircase": staircase(), "performance": {}}, {}, "performance must be null with a rendered comparison"),
        ({"staircase": staircase()}, {"repetitions": 2}, "repetitions must be 1 with staircase"),
        (
            {"staircase": staircase(tracks=[track(max_trials=500)])},
            {"mass_conditions": [{"m1": 0.5 + i, "m2": 0.03} for i in range(5)]},
            "the most trials of a staircase run (500) must be <= 2000 trials (got 2500)",
        ),
        # QUEST+
        (
            {"quest": {"comparison": RENDERED, **QUEST_GRIDS, "lapse": [0.0, 0.9]}},
            {},
            "instruments.quest.lapse[1] must be <= 0.2",
        ),
        (
            {"quest": {"comparison": RENDERED, **QUEST_GRIDS, "min_trials": 50}},
            {},
            "quest.min_trials must be <= max_trials (40)",
        ),
        (
            {
                "quest": {
                    "comparison": RENDERED,
                    "pse": {"min_kg": 0.01, "max_kg": 0.005, "points": 5},
                    "jnd": QUEST_GRIDS["jnd"],
                }
            },
            {},
            "quest.pse.max_kg must be > min_kg",
        ),
        (
            {"quest": {"comparison": REFERENCE, **QUEST_GRIDS, "stimulus_points": 30}},
            {},
            "quest.stimulus_points must be null when the comparison lists its levels",
        ),
        (
            {
                "quest": {
                    "comparison": RENDERED,
                    "pse": {"min_kg": 0.001, "max_kg": 0.1, "points": 200},
                    "jnd": {"min_kg": 0.001, "max_kg": 0.01, "points": 50},
                }
            },
            {},
            "instruments.quest must have at most 500000 cells in its table",
        ),
        # method of limits
        ({"method_of_limits": {"comparison": RENDERED}}, {}, "method_of_limits.comparison must list its levels"),
        (
            {"method_of_limits": {"comparison": {"kind": "rendered", "levels_kg": [0.01, 0.02]}, "allow_same": True}},
            {},
            "allow_same must be false with a rendered comparison",
        ),
        ({"method_of_limits": {"comparison": REFERENCE, "series": 0}}, {}, "method_of_limits.series must be >= 1"),
    ],
)
def test_validation_names_the_field_and_the_rule(instruments, changes, text):
    found = problems(instruments, **changes)
    assert any(text in t for t in found), found


def test_staircase_maps_onto_interleaved_params():
    p = get_preset("weight-jnd-staircase")
    params = p.instruments.staircase.procedure_params()
    assert isinstance(params, InterleavedParams) and params.presentation == "two_interval"
    names = [name for name, _ in params.tracks]
    assert names == ["p25", "p75"]
    p25 = dict(params.tracks)["p25"]
    assert p25 == StaircaseParams(
        start=0.045,
        step_up=0.1,
        step_down=0.3,
        step_changes=((4, 0.5),),
        scale="log",
        min_level=0.001,
        max_level=0.1,
        max_trials=50,
        max_reversals=12,
        threshold_reversals=8,
    )
    assert [t.target for t in p.instruments.staircase.tracks] == [0.25, 0.75]


def test_reference_staircase_walks_the_listed_weights():
    p = protocol({"staircase": staircase(REFERENCE, "linear", [track(start_kg=0.012, step_up=1, step_down=1)])})
    params = p.instruments.staircase.procedure_params()
    one = dict(params.tracks)["p75"]
    assert one.levels == (0.005, 0.01, 0.015, 0.02, 0.025) and one.min_level is None
    assert params.presentation == "yes_no"
    assert p.instruments.staircase.comparison.labels() == {0.005: "A", 0.01: "B", 0.015: "C", 0.02: "D", 0.025: "E"}


def test_quest_and_limits_map_onto_their_params():
    q = protocol({"quest": {"comparison": RENDERED, **QUEST_GRIDS, "target_sd_kg": 0.001}}).instruments.quest
    params = q.procedure_params()
    assert isinstance(params, QuestParams) and params.presentation == "two_interval"
    assert len(params.stimuli) == 41 and params.stimuli[0] == 0.001 and params.stimuli[-1] == 0.1
    assert params.target_sd == 0.001 and params.lapse == (0.0, 0.02, 0.05)
    assert q.max_trials == 40
    lim = protocol({"method_of_limits": {"comparison": REFERENCE, "allow_same": True, "series": 2}}).instruments
    assert lim.method_of_limits.procedure_params() == LimitsParams(
        levels=(0.005, 0.01, 0.015, 0.02, 0.025), series=2, allow_same=True
    )
    assert lim.slots_per_condition == 10


def test_weight_jnd_staircase_preset():
    p = get_preset("weight-jnd-staircase", seed=7)
    assert [c.key for c in p.conditions()][:2] == ["m1=0.5|m2=0.03|size=large", "m1=0.5|m2=0.03|size=medium"]
    assert len(p.conditions()) == 6 and p.slots_per_condition == 100 and p.n_trials == 600
    assert Protocol.from_json(p.to_json()) == p
    assert required_instruments(p) == ("staircase",)
    schedule = build_schedule(p, 99)
    per = Counter(s.condition_key for s in schedule.slots)
    assert set(per.values()) == {100}
    # slot repetition k is the condition's k-th adaptive trial
    for key in per:
        assert [s.repetition for s in schedule.slots if s.condition_key == key] == list(range(100))


# --- per-condition runs -------------------------------------------------------------------


PRESET = get_preset("weight-jnd-staircase")
KEY = PRESET.conditions()[0].key


def interval_answer(heavier: str) -> list[dict]:
    return [{"kind": "interval_judgement", "heavier": heavier}]


def test_adaptive_seed_depends_on_session_and_condition_only():
    a = derive_adaptive_seed(123, KEY)
    assert a == derive_adaptive_seed(123, KEY)
    assert a != derive_adaptive_seed(124, KEY) and a != derive_adaptive_seed(123, PRESET.conditions()[1].key)
    assert 0 <= a < 2**63
    assert derive_adaptive_seed(20110101, "m1=0.5|m2=0.03|size=large") == 5395597084254429671  # golden


def test_run_is_the_procedure_replayed_on_the_conditions_judgements():
    answers = ["first", "second", "second", "first", "first", "second", "first"]
    run = adaptive_run(PRESET, KEY, session_seed=42, trials=[interval_answer(a) for a in answers])
    direct = replay(PRESET.instruments.staircase.procedure_params(), derive_adaptive_seed(42, KEY), answers)
    assert [s.level_kg for s in run.stimuli] == [r.trial.level for r in direct.records]
    assert [s.interval for s in run.stimuli] == [r.trial.interval for r in direct.records]
    assert run.next.level_kg == direct.next_trial().level and run.next.track == direct.next_trial().track
    assert run.next.index == len(answers) and run.next.method == "staircase" and run.next.comparison == "rendered"
    # undo: the run without its last trial presents that trial again
    shorter = adaptive_run(PRESET, KEY, session_seed=42, trials=[interval_answer(a) for a in answers[:-1]])
    assert shorter.next == run.stimuli[-1]
    # a restart (a fresh replay) and a re-run trial see the same stimulus
    assert adaptive_run(PRESET, KEY, session_seed=42, trials=[interval_answer(a) for a in answers]).next == run.next


def test_ratings_and_stored_form_of_answers_are_read():
    assert procedure_answer(PRESET, [{"kind": "interval_judgement", "heavier": "second"}]) == "second"
    assert procedure_answer(PRESET, []) is None
    with pytest.raises(ProtocolError, match="has no comparison judgement"):
        adaptive_run(PRESET, KEY, session_seed=1, trials=[[]])
    with pytest.raises(ProtocolError, match="no condition"):
        adaptive_run(PRESET, "nope", session_seed=1, trials=[])
    with pytest.raises(ProtocolError, match="answer must be 'first' or 'second'"):
        adaptive_run(PRESET, KEY, session_seed=1, trials=[interval_answer("left")])
    with pytest.raises(ProtocolError, match="no adaptive instrument"):
        adaptive_run(get_preset("rahman2011-exp1"), "m1=0.5|m2=0.03|size=large", session_seed=1, trials=[])


def test_a_full_run_against_the_virtual_observer_finishes_uncensored():
    observer = PsychometricObserver(pse=0.03, weber=0.1, lapse=0.02, order_bias=0.3, seed=3)
    trials: list[list[dict]] = []
    run = adaptive_run(PRESET, KEY, session_seed=5, trials=trials)
    while not run.finished:
        trial = run.next
        assert trial.index == len(trials)
        # the observer answers like the procedures' Trial: level and interval
        trials.append(
            interval_answer(observer.answer(type("T", (), {"level": trial.level_kg, "interval": trial.interval})))
        )
        run = adaptive_run(PRESET, KEY, session_seed=5, trials=trials)
    state = run.state
    assert 24 <= state.n_trials <= 100
    assert all(t.finished and len(t.reversals) >= 8 for t in state.tracks.values())
    pse, jnd = state.pse_jnd("p25", "p75")
    assert abs(pse - 0.03) <= 2 * 0.003 and 0 < jnd < 0.01  # within 2 JND of the observer's PSE
    levels = [s.level_kg for s in run.stimuli]
    assert min(levels) > 0.001 and max(levels) < 0.1  # never at the range's ends: no censoring
    for name in ("p25", "p75"):  # every two trials of a track: once first, once second
        intervals = [s.interval for s in run.stimuli if s.track == name]
        assert all(sorted(intervals[i : i + 2]) == [1, 2] for i in range(0, len(intervals) - 1, 2))


def test_rendered_lifts_put_the_comparison_in_its_interval():
    stim = AdaptiveStimulus(KEY, "staircase", "rendered", 0, "p25", 0.012, interval=2)
    first, second = rendered_lifts(PRESET, stim.to_dict())
    assert first == ConstantMass(m1=0.5, m2=0.03) and second == ConstantMass(m1=0.5, m2=0.012)
    first, second = rendered_lifts(PRESET, AdaptiveStimulus(KEY, "staircase", "rendered", 0, "p25", 0.012, interval=1))
    assert first == ConstantMass(m1=0.5, m2=0.012) and second == ConstantMass(m1=0.5, m2=0.03)
    law = {"kind": "exponential", "label": "1.a", "final": 0.5, "amplitude": 6, "rate": 6}
    p = protocol({"staircase": staircase({**RENDERED, "m1": "standard"})}, masses=[law])
    comp = comparison_mass(p, p.conditions()[0].key, 0.01)
    assert isinstance(comp, ExponentialMass) and comp.m2 == 0.01 and comp.final == 0.5 and comp.label is None


def test_stimulus_round_trips_through_json():
    stim = adaptive_run(PRESET, KEY, session_seed=9, trials=[]).next
    assert AdaptiveStimulus.from_dict(json.loads(json.dumps(stim.to_dict()))) == stim
    with pytest.raises(ProtocolError, match="lacks"):
        AdaptiveStimulus.from_dict({"level_kg": 0.01})


# --- prompts and answers -------------------------------------------------------------------


def test_rendered_trial_asks_which_lift_felt_heavier():
    stim = adaptive_run(PRESET, KEY, session_seed=9, trials=[]).next
    prompt = next_prompt(PRESET, [], trial_seed=1, stimulus=stim)
    assert prompt.kind == "interval_judgement" and prompt.allowed == ("first", "second")
    assert prompt.method == "staircase" and prompt.presentations == 1
    shown = prompt.for_subject()
    text = json.dumps(shown)  # the subject learns neither the level, nor the track, nor which lift was which
    assert str(stim.level_kg) not in text and stim.track not in text and shown["reference_label"] is None
    answer = {"kind": "interval_judgement", "heavier": "first"}
    validate_answer(PRESET, [], answer, trial_seed=1, stimulus=stim)
    assert trial_complete(PRESET, [answer], trial_seed=1, stimulus=stim.to_dict())
    for bad, field in (
        ({"kind": "interval_judgement", "heavier": "left"}, "heavier"),
        ({"kind": "weight_judgement", "reference_kg": 0.01, "judgement": "heavier"}, "kind"),
        ({"kind": "weight_estimate", "value_kg": 0.01}, "kind"),
        ({"kind": "maneuverability", "value": 1}, "kind"),
    ):
        with pytest.raises(AnswerRejected) as info:
            validate_answer(PRESET, [], bad, trial_seed=1, stimulus=stim)
        assert info.value.field == field
    with pytest.raises(AnswerRejected, match="already judged"):
        validate_answer(PRESET, [answer], answer, trial_seed=1, stimulus=stim)


def test_reference_trial_names_the_weight_to_hand_over():
    p = protocol(
        {"maneuverability": True, "method_of_limits": {"comparison": REFERENCE, "allow_same": True}},
    )
    key = p.conditions()[0].key
    stim = adaptive_run(p, key, session_seed=3, trials=[]).next
    assert (stim.level_kg, stim.reference_label, stim.series) == (0.025, "E", 0)  # descending from the heaviest
    assert next_prompt(p, [], trial_seed=0, stimulus=stim).kind == "maneuverability"
    rated = [{"kind": "maneuverability", "value": 1}]
    prompt = next_prompt(p, rated, trial_seed=0, stimulus=stim)
    assert prompt.kind == "weight_judgement" and prompt.reference_label == "E" and prompt.reference_kg == 0.025
    assert prompt.allowed == ("heavier", "same", "lighter") and prompt.method == "method_of_limits"
    assert "reference_kg" not in prompt.for_subject()
    with pytest.raises(AnswerRejected) as info:
        validate_answer(
            p,
            rated,
            {"kind": "weight_judgement", "reference_label": "A", "judgement": "same"},
            trial_seed=0,
            stimulus=stim,
        )
    assert info.value.field == "reference_label"
    judged = [*rated, {"kind": "weight_judgement", "reference_label": "E", "judgement": "lighter"}]
    validate_answer(p, rated, judged[-1], trial_seed=0, stimulus=stim)
    assert trial_complete(p, judged, trial_seed=0, stimulus=stim)
    nxt = adaptive_run(p, key, session_seed=3, trials=[judged]).next
    assert (nxt.level_kg, nxt.reference_label) == (0.02, "D")


def test_adaptive_protocols_need_the_stimulus_and_others_refuse_it():
    stim = adaptive_run(PRESET, KEY, session_seed=9, trials=[]).next
    with pytest.raises(ProtocolError, match="needs its adaptive stimulus"):
        next_prompt(PRESET, [], trial_seed=1)
    with pytest.raises(ProtocolError, match="no adaptive instrument"):
        next_prompt(get_preset("rahman2011-exp1"), [], trial_seed=1, stimulus=stim)
    q = protocol({"quest": {"comparison": RENDERED, **QUEST_GRIDS}})
    with pytest.raises(ProtocolError, match="this protocol runs quest"):
        next_prompt(q, [], trial_seed=1, stimulus=stim)
    with pytest.raises(AnswerRejected, match="interval_judgement needs an adaptive instrument"):
        validate_answer(
            get_preset("rahman2011-exp1"), [], {"kind": "interval_judgement", "heavier": "first"}, trial_seed=1
        )


def test_api_accepts_the_interval_judgement_body():
    adapter = TypeAdapter(Answer)
    assert adapter.validate_python({"kind": "interval_judgement", "heavier": "second"}).model_dump() == {
        "kind": "interval_judgement",
        "heavier": "second",
    }
    with pytest.raises(ValidationError):
        adapter.validate_python({"kind": "interval_judgement", "heavier": "both"})


def test_preset_length_is_the_documented_one():
    # docs/protocols.md: 54 trials per condition on average (200 virtual subjects); here
    # 30 of them, so the mean may stray by about 1.5 trials (SD ~5.5 / sqrt(30) ≈ 1).
    params = PRESET.instruments.staircase.procedure_params()
    counts = []
    for seed in range(30):
        observer = PsychometricObserver(pse=0.03, weber=0.1, lapse=0.02, seed=seed)
        state = replay(params, seed, [])
        while not state.finished:
            state = state.answer(observer.answer(state.next_trial()))
        counts.append(state.n_trials)
    assert 51 <= sum(counts) / len(counts) <= 57
    assert max(counts) <= PRESET.slots_per_condition
