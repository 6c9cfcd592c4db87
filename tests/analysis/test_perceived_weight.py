"""The descending reference series and censored summaries (hand-computed values)."""

from __future__ import annotations

import pytest

from app.analysis import SeriesEstimate, series_estimate, summarize_perceived_weight

from .conftest import close

REFS = [0.10, 0.09, 0.08, 0.07, 0.06, 0.05, 0.04, 0.03, 0.02, 0.01]


def test_same_stops_at_that_reference():
    est = series_estimate(REFS, ["lighter"] * 4 + ["same"])
    assert est == SeriesEstimate(0.06, None, 4)


def test_heavier_gives_the_midpoint_with_the_previous_reference():
    est = series_estimate(REFS, ["lighter"] * 4 + ["heavier"])
    close(est.value_kg, 0.065)
    assert est.censored is None and est.stop_index == 4


def test_heavier_at_the_first_reference_is_censored_above():
    assert series_estimate(REFS, ["Heavier"]) == SeriesEstimate(None, "above", 0)


def test_same_at_the_first_reference_is_in_range():
    assert series_estimate(REFS, ["same"]) == SeriesEstimate(0.10, None, 0)


def test_lighter_than_every_reference_is_censored_below_not_001():
    assert series_estimate(REFS, ["lighter"] * 10) == SeriesEstimate(None, "below", None)


def test_stop_at_the_last_reference():
    close(series_estimate(REFS, ["lighter"] * 9 + ["heavier"]).value_kg, 0.015)
    assert series_estimate(REFS, ["lighter"] * 9 + ["same"]).value_kg == 0.01


def test_judgements_after_the_stop_are_ignored():
    assert series_estimate(REFS, ["lighter", "same", "heavier"]).value_kg == 0.09


@pytest.mark.parametrize(
    "refs,judgements,match",
    [
        ([0.01, 0.02], ["lighter"], "strictly descending"),
        (REFS, ["lighter", "maybe"], "judgement 1"),
        (REFS, ["lighter"] * 3, "ended after 3 of 10"),
        (REFS[:2], ["lighter"] * 3, "3 judgements for 2"),
        ([0.1, -0.1], ["same"], "positive"),
    ],
)
def test_bad_series(refs, judgements, match):
    with pytest.raises(ValueError, match=match):
        series_estimate(refs, judgements)


def test_summary_counts_censored_apart():
    obs = [
        series_estimate(REFS, ["lighter"] * 4 + ["same"]),  # 0.06
        series_estimate(REFS, ["lighter"] * 5 + ["heavier"]),  # 0.055
        {"value_kg": 0.05, "censored": None},
        0.07,
        {"value_kg": None, "censored": "below"},
        series_estimate(REFS, ["heavier"]),  # above
        series_estimate(REFS, ["lighter"] * 10),  # below
    ]
    s = summarize_perceived_weight(obs)
    assert (s.n, s.n_below, s.n_above, s.n_total) == (4, 2, 1, 7)
    values = [0.06, 0.055, 0.05, 0.07]
    mean = sum(values) / 4
    sd = (sum((v - mean) ** 2 for v in values) / 3) ** 0.5
    close([s.mean_kg, s.sd_kg], [mean, sd], rtol=1e-12)


def test_summary_edge_cases():
    assert summarize_perceived_weight([]).mean_kg is None
    one = summarize_perceived_weight([0.05])
    assert one.n == 1 and one.sd_kg is None
    with pytest.raises(ValueError, match="censored must be one of"):
        summarize_perceived_weight([{"value_kg": 0.05, "censored": "left"}])
    with pytest.raises(ValueError, match="no numeric value_kg"):
        summarize_perceived_weight([{"value_kg": None}])
