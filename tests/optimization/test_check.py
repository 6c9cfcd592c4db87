"""The optimize check on a few virtual subjects, and their individual optima."""

from __future__ import annotations

import json

import pytest

from app.cli import main
from app.optimization import expected_rating, run_check, true_objective
from app.protocols import Protocol, get_preset
from sim_backend import VirtualSubject

pytestmark = [pytest.mark.nodb, pytest.mark.slow]


def test_expected_rating_is_the_mean_of_the_rounded_clipped_rating():
    assert expected_rating(0.0, 0.15, -2, 2) == pytest.approx(0.0, abs=1e-12)
    assert expected_rating(10.0, 0.15, -2, 2) == pytest.approx(2.0)
    assert expected_rating(0.5, 0.15, -2, 2) == pytest.approx(0.5)  # halfway between 0 and 1


def _grid_values(subject, protocol):
    # a 9 x 9 grid of the preset's space (medium box)
    m1s = [0.4 + 0.25 * i for i in range(9)]
    m2s = [0.01 + 0.01 * j for j in range(9)]
    return {(m1, m2): true_objective(subject, protocol, "medium", {"m1": m1, "m2": m2}) for m1 in m1s for m2 in m2s}


def _rating_only(protocol):
    data = protocol.model_dump(mode="json")
    data["optimize"]["objective"] = {"maneuverability": 1.0}
    return Protocol.model_validate(data)


def test_subjects_have_interior_optima_that_differ():
    # the subjects' preferences: their expected rating alone, subjects 0-2
    p = _rating_only(get_preset("rahman2011-optimize"))
    optima = []
    for seed in range(3):
        values = _grid_values(VirtualSubject(seed, "medium"), p)
        optima.append(max(values, key=values.get))
        # the objective falls off towards the heavy corner
        assert values[(2.4, 0.09)] < max(values.values()) - 0.2
    assert all(0.01 < m2 < 0.09 for _, m2 in optima)
    assert len(set(optima)) > 1


def _near_top(values) -> float:
    top, worst = max(values.values()), min(values.values())
    return sum((top - v) / (top - worst) <= 0.1 for v in values.values()) / len(values)


def test_the_presets_objective_has_a_narrow_peak_where_the_rating_tops_out():
    # subjects 0-2: the rating alone is within 10 % of its best on 28 % of the grid (its
    # top of scale), the preset's objective (rating, PLF, peak acceleration) on 10 %
    p = get_preset("rahman2011-optimize")
    rating, preset = [], []
    for seed in range(3):
        subject = VirtualSubject(seed, "medium")
        rating.append(_near_top(_grid_values(subject, _rating_only(p))))
        preset.append(_near_top(_grid_values(subject, p)))
        # the best m2 at the light end of m1 lies above the range's low end
        m2s = [0.01 + 0.0025 * j for j in range(9)]
        best = max(m2s, key=lambda m2: true_objective(subject, p, "medium", {"m1": 0.4, "m2": m2}))
        assert 0.01 < best < 0.03
    assert sum(rating) / 3 >= 0.2 and sum(preset) / 3 <= 0.15


def test_the_optimizer_beats_random_search_and_the_grid_on_a_small_check():
    # 3 subjects, budget 12, seed 0 (optimizer 0.07, random 0.11, grid 0.15): the
    # optimizer's mean regret is below each baseline's by at least 0.02, and no
    # recommendation is off by more than 20 %
    result = run_check(
        get_preset("rahman2011-optimize"), subjects=3, budget=12, seed=0, box="medium", optimum_points=64
    )
    m = result.mean_regret
    assert m["optimizer"] + 0.02 < m["random"], m
    assert m["optimizer"] + 0.02 < m["grid"], m
    assert max(s.regret for s in result.subjects) <= 0.2, [s.regret for s in result.subjects]
    data = result.to_dict()
    assert set(data["subjects"][0]) >= {"subject", "recommended", "optimum", "regret", "within_10pct"}
    assert set(data["mean_regret"]) == {"optimizer", "random", "grid"}


def test_the_command_prints_json_and_refuses_bad_arguments(capsys):
    assert main(["optimize-check", "--budget", "2"]) == 2
    assert "--budget 4..100" in capsys.readouterr().err
    assert main(["optimize-check", "--subjects", "1", "--budget", "4", "--seed", "3", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert [s["subject"] for s in data["subjects"]] == [300_000]
    assert set(data["subjects"][0]["recommended"]) == {"m1", "m2"}
