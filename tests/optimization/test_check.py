"""The optimize check on a few virtual subjects, and their individual optima."""

from __future__ import annotations

import json

import pytest

from app.cli import main
from app.optimization import expected_rating, run_check, true_objective
from app.protocols import get_preset
from sim_backend import VirtualSubject

pytestmark = [pytest.mark.nodb, pytest.mark.slow]


def test_expected_rating_is_the_mean_of_the_rounded_clipped_rating():
    assert expected_rating(0.0, 0.15, -2, 2) == pytest.approx(0.0, abs=1e-12)
    assert expected_rating(10.0, 0.15, -2, 2) == pytest.approx(2.0)
    assert expected_rating(0.5, 0.15, -2, 2) == pytest.approx(0.5)  # halfway between 0 and 1


def test_subjects_have_interior_optima_that_differ():
    # on a 9 x 9 grid of the preset's space (medium box), subjects 0-2
    p = get_preset("rahman2011-optimize")
    m1s = [0.4 + 0.25 * i for i in range(9)]
    m2s = [0.01 + 0.01 * j for j in range(9)]
    optima = []
    for seed in range(3):
        subject = VirtualSubject(seed, "medium")
        values = {(m1, m2): true_objective(subject, p, "medium", {"m1": m1, "m2": m2}) for m1 in m1s for m2 in m2s}
        optima.append(max(values, key=values.get))
        # the objective falls off towards the heavy corner
        assert values[(m1s[-1], m2s[-1])] < max(values.values()) - 0.2
    assert all(0.01 < m2 < 0.09 for _, m2 in optima)
    assert len(set(optima)) > 1


def test_the_optimizer_beats_random_search_on_a_small_check():
    # 3 subjects, budget 12, seed 0: every recommendation within 10 % of the optimum and
    # the optimizer's mean regret below random search's (tolerance: the stated 10 %)
    result = run_check(
        get_preset("rahman2011-optimize"), subjects=3, budget=12, seed=0, box="medium", optimum_points=64
    )
    assert result.within_10pct == 1.0, [s.regret for s in result.subjects]
    assert result.mean_regret["optimizer"] < result.mean_regret["random"]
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
