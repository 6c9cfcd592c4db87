"""Optimize protocols: schema rules, the schedule, the objective, and the replayed search."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from app.protocols import (
    OptimizeStimulus,
    OptimizeTrial,
    Protocol,
    ProtocolError,
    build_schedule,
    confirm_stimulus,
    get_preset,
    objective_value,
    optimize_run,
    validation_problems,
)

pytestmark = pytest.mark.nodb


def _data(**optimize):
    data = get_preset("rahman2011-optimize").model_dump(mode="json")
    data["optimize"].update(optimize)
    return data


def _problems(data) -> list[str]:
    with pytest.raises(ValidationError) as info:
        Protocol.model_validate(data)
    return [str(p) for p in validation_problems(info.value)]


def test_a_protocol_without_optimize_keeps_its_json():
    exp1 = get_preset("rahman2011-exp1")
    assert "optimize" not in exp1.to_json()
    assert Protocol.from_json(exp1.to_json()) == exp1


def test_the_preset_round_trips_and_counts_its_trials():
    p = get_preset("rahman2011-optimize")
    assert Protocol.from_json(p.to_json()) == p
    assert p.n_trials == 3 * (20 + 2 * 3)
    keys = {c.key for c in p.conditions() if c.is_optimize}
    assert keys == {
        f"{prefix}|size={b}" for prefix in ("optimize", "optimize-best") for b in ("large", "medium", "small")
    }
    assert p.condition("optimize|size=small").to_dict()["optimize"] == "search"
    assert "optimize" not in p.condition("m1=1.0|m2=0.03|size=small").to_dict()


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        ({"budget": 10, "initial": 10}, "optimize.initial must be < budget (10)"),
        ({"m1_kg": [2.0, 1.0]}, "optimize.m1_kg must be a range [low, high] with low < high"),
        ({"m1_kg": 1.0, "m2_kg": 0.03}, "optimize needs at least one parameter given as a range [low, high]"),
        ({"amplitude_kg": [1.0, 6.0]}, "optimize.amplitude_kg must be null with law 'constant'"),
        ({"objective": {"peak_acceleration": 0}}, "optimize.objective needs at least one weight > 0"),
        (
            {"objective": {"performance": {"motion": 1.0}}},
            "optimize.objective.performance.motion needs the criterion in instruments.performance.criteria",
        ),
        ({"confirmation": {"compare_with": "nope"}}, "optimize.confirmation.compare_with must name a mass condition"),
    ],
)
def test_broken_rules_name_the_field(change, expected):
    problems = _problems(_data(**change))
    assert any(p.startswith(expected) for p in problems), problems


def test_the_rest_of_the_protocol_must_fit_a_search():
    data = _data()
    data["repetitions"] = 2
    assert "repetitions must be 1 with optimize" in " ".join(_problems(data))
    data = _data()
    data["instruments"]["maneuverability"] = False
    data["instruments"]["performance"] = {}
    assert any(p.startswith("optimize.objective.maneuverability must be 0") for p in _problems(data))
    data = _data()
    data["instruments"]["weight_estimation"] = {"references_kg": [0.05, 0.02]}
    assert any(p.startswith("optimize must be null with instruments.weight_estimation") for p in _problems(data))


def test_the_schedule_searches_each_box_then_confirms_blinded():
    p = get_preset("rahman2011-optimize")
    schedule = build_schedule(p, 42)
    assert len(schedule) == p.n_trials
    keys = schedule.condition_keys
    for block in range(3):
        part = keys[block * 26 : (block + 1) * 26]
        box = part[0].split("size=")[1]
        assert part[:20] == [f"optimize|size={box}"] * 20
        assert sorted(part[20:]) == sorted([f"optimize-best|size={box}"] * 3 + [f"m1=1.0|m2=0.03|size={box}"] * 3)
    assert [s.repetition for s in schedule.slots[:20]] == list(range(20))
    assert build_schedule(p, 42) == schedule
    # the confirmation order is drawn: some seed puts the fixed arm first
    firsts = {build_schedule(p, s).condition_keys[20].startswith("optimize-best") for s in range(10)}
    assert firsts == {True, False}


def test_objective_value_normalizes_each_term():
    p = Protocol.model_validate(_data(objective={"maneuverability": 1.0, "peak_load_force": 1.0}))
    best = objective_value(p.optimize, [{"kind": "maneuverability", "value": 2}], {"peak_load_force": 0.0})
    worst = objective_value(p.optimize, [{"kind": "maneuverability", "value": -2}], {"peak_load_force": 1e9})
    mid = objective_value(p.optimize, [{"kind": "maneuverability", "value": 0}], {"peak_load_force": 1.0})
    assert best == pytest.approx(1.0) and worst == pytest.approx(0.0, abs=1e-8) and mid == pytest.approx(0.5)
    with pytest.raises(ProtocolError, match="no maneuverability rating"):
        objective_value(p.optimize, [], {"peak_load_force": 1.0})


def _rating(point) -> int:
    # a smooth objective with its peak at m1 = 0.8, m2 = 0.03, on the 5-point scale
    return round(max(-2.0, min(2.0, 2 - 4 * (point["m1"] - 0.8) ** 2 - 2000 * (point["m2"] - 0.03) ** 2)))


def _search(p, session_seed, n):
    trials, stimuli = [], []
    for _ in range(n):
        run = optimize_run(p, "medium", session_seed=session_seed, trials=trials)
        stimuli.append(run.next)
        trials.append(
            OptimizeTrial(run.next.point, [{"kind": "maneuverability", "value": _rating(run.next.point)}], {})
        )
    return trials, stimuli


#: The search tests' objective: the synthetic rating alone (its trials have no metrics).
RATING_ONLY = {"maneuverability": 1.0}


def test_the_search_is_a_function_of_its_trials_and_seed():
    p = Protocol.model_validate(_data(objective=RATING_ONLY))
    trials, stimuli = _search(p, 7, 8)
    # a replay of any prefix proposes what was proposed then
    for k in (0, 3, 7):
        assert optimize_run(p, "medium", session_seed=7, trials=trials[:k]).next == stimuli[k]
    assert optimize_run(p, "medium", session_seed=8, trials=[]).next != stimuli[0]
    assert [s.proposal for s in stimuli] == list(range(8))
    assert stimuli[0].predicted is None and stimuli[6].predicted is not None
    s = stimuli[6]
    assert OptimizeStimulus.from_dict(s.to_dict()) == s
    assert s.to_dict()["kind"] == "optimize"
    assert s.masses == {"kind": "constant", "label": None, "m1": s.point["m1"], "m2": s.point["m2"]}
    for name, (lo, hi) in p.optimize.ranges.items():
        assert all(lo <= t.point[name] <= hi for t in trials)


def test_a_spent_budget_recommends_near_the_peak_and_confirms_it():
    # over a space of its own (the synthetic objective's, not the preset's)
    p = Protocol.model_validate(_data(budget=16, objective=RATING_ONLY, m1_kg=[0.4, 2.4], m2_kg=[0.01, 0.09]))
    trials, _ = _search(p, 3, 16)
    run = optimize_run(p, "medium", session_seed=3, trials=trials)
    assert run.finished and run.next is None
    rec = run.recommended
    # the objective is flat-topped at +2 (about m1 0.5-1.1, m2 0.02-0.04): the recommendation lies on it
    assert _rating(rec.point) == 2
    for name, (lo, hi) in rec.interval.items():
        assert lo <= rec.point[name] <= hi
    assert run.surface is not None and {run.surface.x, run.surface.y} == {"m1", "m2"}
    assert len(run.surface.mean) == len(run.surface.ys) and len(run.surface.mean[0]) == len(run.surface.xs)
    best = confirm_stimulus(p, run, "recommended")
    fixed = confirm_stimulus(p, run, "fixed")
    assert best.phase == fixed.phase == "confirm" and best.point == rec.point
    assert fixed.masses == {"kind": "constant", "label": None, "m1": 1.0, "m2": 0.03}
    with pytest.raises(ProtocolError, match="more than the budget"):
        optimize_run(p, "medium", session_seed=3, trials=trials + trials[:1])
