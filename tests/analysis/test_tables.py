"""Summary tables over plain records, against hand-computed values and the paper's Table 2."""

from __future__ import annotations

import itertools
import statistics

import pytest
from scipy import stats

from app.analysis import (
    compare_experiments,
    criterion_scores,
    describe,
    force_excess,
    maneuverability_table,
    measure_table,
    perceived_weight_table,
)

from .conftest import close

# Table 2 (medium box): (m1, m2) -> (mean, SD) as published.
TABLE_2 = {
    (0.5, 0.03): (2.00, 0.00),
    (1.0, 0.03): (2.00, 0.00),
    (1.5, 0.03): (1.50, 0.55),
    (2.0, 0.03): (1.17, 0.41),
    (0.5, 0.06): (1.00, 0.00),
    (1.0, 0.06): (0.83, 0.41),
    (1.5, 0.06): (0.67, 0.52),
    (2.0, 0.06): (0.33, 1.21),
    (0.5, 0.09): (0.17, 0.75),
    (1.0, 0.09): (1.00, 0.63),
    (1.5, 0.09): (-0.17, 0.98),
    (2.0, 0.09): (-0.17, 0.98),
}


def _six_scores(mean, sd):
    """Six integer scores in -2..+2 whose mean and sample SD round to the published pair."""
    for combo in itertools.combinations_with_replacement(range(-2, 3), 6):
        if round(statistics.mean(combo), 2) == mean and round(statistics.stdev(combo), 2) == sd:
            return list(combo)
    raise AssertionError(f"no six scores fit {mean} ({sd})")


@pytest.fixture(scope="module")
def table2_records():
    records = []
    for (m1, m2), (mean, sd) in TABLE_2.items():
        for subject, score in enumerate(_six_scores(mean, sd)):
            records.append(dict(subject=subject, m1_kg=m1, m2_kg=m2, size="M", measure="maneuverability", value=score))
    return records


def test_maneuverability_table_reproduces_table_2(table2_records):
    table = maneuverability_table(
        table2_records + [dict(subject=0, m1_kg=0.5, m2_kg=0.03, size="M", measure="perceived_weight", value=9.0)],
        measure="maneuverability",
    )
    assert len(table.rows) == 12
    for row in table.rows:
        mean, sd = TABLE_2[(row["m1_kg"], row["m2_kg"])]
        assert row["n"] == 6
        assert round(row["mean"], 2) == mean and round(row["sd"], 2) == sd
    assert table.optimum == {"M": [(0.5, 0.03), (1.0, 0.03)]}
    assert sorted(table.negative["M"]) == [(1.5, 0.09), (2.0, 0.09)]
    assert len(table.positive["M"]) == 10
    ranks = [r["rank"] for r in table.rows]
    assert ranks[:2] == [1, 1] and ranks[2] == 3 and ranks == sorted(ranks)
    assert [r["sign"] for r in table.rows][-2:] == ["negative", "negative"]
    assert [r["optimum"] for r in table.rows].count(True) == 2


def test_describe_hand_computed():
    records = [
        dict(size="L", value=1.0),
        dict(size="L", value=2.0),
        dict(size="L", value=4.0),
        dict(size="S", value=3.0),
        dict(size="S", value=None),
        dict(size=None, value=5.0),
    ]
    rows = describe(records, by=["size"])
    assert [r["size"] for r in rows] == ["L", "S", None]
    close([rows[0]["mean"], rows[0]["sd"]], [7 / 3, (7 / 3) ** 0.5], rtol=1e-12)
    assert rows[0]["n"] == 3 and rows[1] == {"size": "S", "n": 1, "mean": 3.0, "sd": None}
    assert describe([dict(value=1.0), dict(value=3.0)])[0]["sd"] == pytest.approx(2**0.5)
    with pytest.raises(ValueError, match="numeric"):
        describe([dict(value="high")])


def test_perceived_weight_table_kg_newton_and_percent():
    records = [
        dict(subject=s, m1_kg=0.5, m2_kg=0.03, size="L", value=v, censored=None)
        for s, v in enumerate([0.005, 0.006, 0.0045])
    ] + [
        dict(subject=3, m1_kg=0.5, m2_kg=0.03, size="L", value=None, censored="below"),
        dict(subject=0, m1_kg=0.5, m2_kg=0.03, size="S", value=0.01, censored=None),
    ]
    rows = perceived_weight_table(records)
    large = rows[0]
    assert (large["size"], large["n"], large["n_below"], large["n_above"]) == ("L", 3, 1, 0)
    mean = (0.005 + 0.006 + 0.0045) / 3
    close(large["mean_kg"], mean, rtol=1e-12)
    close(large["mean_N"], mean * 9.81, rtol=1e-12)
    close(large["m2g_N"], 0.2943, rtol=1e-12)
    close(large["pct_of_m2g"], 100 * mean / 0.03, rtol=1e-12)
    close(large["sd_N"], statistics.stdev([0.005, 0.006, 0.0045]) * 9.81, rtol=1e-12)
    assert rows[1]["size"] == "S" and rows[1]["sd_kg"] is None


def _plf(subject, size, value, law=None, m1=None):
    rec = dict(subject=subject, size=size, measure="peak_load_force", value=value)
    return rec | ({"mass_law": law} if law else {"m1_kg": m1, "m2_kg": 0.03})


def test_measure_table_and_compare_experiments():
    exp1 = [_plf(s, "L", 2.9 + 0.1 * s, m1=0.5) for s in range(5)]
    exp1 += [_plf(0, "L", 3.1, m1=0.5)]  # a second trial of subject 0: mean 3.0
    exp1 += [_plf(s, "L", 3.0 + 0.1 * s, m1=1.0) for s in range(5)]
    exp2 = [_plf(s, "L", 1.3 + 0.05 * s * s, law="1.a") for s in range(1, 6)]  # 0 absent
    exp2 += [_plf(s, "L", 1.8, law="2.a") for s in range(5)]
    table = measure_table(exp1, "peak_load_force")
    assert [(r["m1_kg"], r["n"]) for r in table] == [(0.5, 6), (1.0, 5)]
    rows = compare_experiments(exp1, exp2, "peak_load_force", pairs=[((0.5, 0.03), "1.a"), ((1.0, 0.03), "2.a")])
    first = rows[0]
    s1 = {0: 3.0, 1: 3.0, 2: 3.1, 3: 3.2, 4: 3.3}
    s2 = {s: 1.3 + 0.05 * s * s for s in range(1, 6)}
    assert (first["n1"], first["n2"], first["n_paired"], first["df"]) == (5, 5, 4, 3)
    m1, m2 = statistics.mean(s1.values()), statistics.mean(s2.values())
    close([first["mean1"], first["mean2"]], [m1, m2], rtol=1e-12)
    close(first["change_pct"], 100 * (m2 - m1) / m1, rtol=1e-12)
    paired = [1, 2, 3, 4]
    ref = stats.ttest_rel([s2[s] for s in paired], [s1[s] for s in paired])
    close([first["t"], first["p"]], [ref.statistic, ref.pvalue])
    close(first["mean_diff"], statistics.mean(s2[s] - s1[s] for s in paired), rtol=1e-12)
    assert rows[1]["mass_law"] == "2.a" and rows[1]["n_paired"] == 5


def test_criterion_scores_in_the_chapter_order():
    records = [
        dict(criterion=c, mass_law=law, size="S", value=v)
        for c in ["safety", "motion", "ease of use"]
        for law, v in (("1.a", 2), ("2.a", 1))
    ]
    records.append(dict(criterion="motion", mass_law="1.a", size="S", value=3))
    rows = criterion_scores(records)
    assert [r["criterion"] for r in rows] == ["motion"] * 2 + ["safety"] * 2 + ["ease of use"] * 2
    assert rows[0] == {
        "criterion": "motion",
        "mass_law": "1.a",
        "size": "S",
        "n": 2,
        "mean": 2.5,
        "sd": pytest.approx(0.5**0.5),
    }


def test_force_excess_per_subject_and_condition():
    base = dict(m1_kg=0.5, m2_kg=0.03, size="M")
    records = [
        dict(base, subject=1, measure="peak_load_force", value=2.6),
        dict(base, subject=1, measure="peak_load_force", value=2.8),
        dict(base, subject=1, measure="perceived_weight", value=0.005),
        dict(base, subject=2, measure="peak_load_force", value=2.5),
        dict(base, subject=2, measure="perceived_weight", value=None, censored="below"),
        dict(base, subject=3, measure="perceived_weight", value=0.004),  # no force: left out
    ]
    rows = force_excess(records)
    assert [r["subject"] for r in rows] == [1, 2]
    close(rows[0]["plf_N"], 2.7, rtol=1e-12)
    close(rows[0]["excess_N"], 2.7 - 0.005 * 9.81, rtol=1e-12)
    assert rows[1]["excess_N"] is None and rows[1]["censored"] == "below"
