"""The default cohort against the chapter's tables (Rahman & Ikeura 2011), from the checked-in fit.

Recomputes `sim_backend.calibrate.cohort_table` for the default cohort (10 subjects,
seeds 0-9, deterministic) and holds the calibration's bounds: the novel law's peak
acceleration ratio within ±25 % of the chapter's, its PLF ratio below 1 (and above the
resistance bound), Table 4's velocities within ±1 SD, Table 3's orderings, Table 2's
rank correlation and cells, the perceived weight, and the between-subject spread.
"""

import pytest

from sim_backend import DEFAULT_COHORT, AssistParams
from sim_backend.calibrate import CHAPTER, cohort_table, format_table, main
from sim_backend.cohort import FITTED_FIELDS
from sim_backend.default_cohort import FITTED


@pytest.fixture(scope="module")
def table():
    return cohort_table(DEFAULT_COHORT)


def test_default_cohort_is_the_checked_in_fit():
    assert {name: getattr(DEFAULT_COHORT, name) for name in FITTED_FIELDS} == FITTED


@pytest.mark.parametrize("key", list(CHAPTER["accel_novel"]))
def test_novel_law_halves_peak_acceleration_like_the_chapter(table, key):
    target = CHAPTER["accel_novel"][key][0] / CHAPTER["accel_constant"][key][0]
    assert table.cells[key]["a_ratio"] == pytest.approx(target, rel=0.25)


@pytest.mark.parametrize("key", list(CHAPTER["plf_novel"]))
def test_novel_law_lowers_the_plf_down_toward_the_resistance_bound(table, key):
    # Under Eq. 3 the resistance mu m2 g is a floor under the PLF (at the novel trial's
    # peak velocity dvd/dt = 0, so f = mu m2 g tanh(v / v_eps)): the ratio cannot fall
    # below mu m2 g / PLF_constant at our force scale, whatever the operator does.
    c = table.cells[key]
    resistance = AssistParams(m2=0.03).resistance
    assert c["plf_n"] >= resistance * 0.99
    assert c["plf_bound"] <= c["plf_ratio"] < 1.0


@pytest.mark.parametrize("key", list(CHAPTER["velocity_constant"]))
def test_peak_velocity_within_one_sd_of_table4(table, key):
    mean, sd = CHAPTER["velocity_constant"][key]
    assert abs(table.cells[key]["v_c"] - mean) <= sd


def test_plf_orderings_of_table3(table):
    for final in (0.5, 1.0):
        plf = [table.cells[(b, final)]["plf_c"] for b in ("large", "medium", "small")]
        assert plf[0] > plf[1] > plf[2]
    for b in ("large", "medium", "small"):
        assert table.cells[(b, 1.0)]["plf_c"] >= table.cells[(b, 0.5)]["plf_c"]


def test_maneuverability_follows_table2(table):
    assert table.spearman >= 0.8
    assert table.within_sd >= 10


def test_perceived_weight_is_about_18_percent_of_m2_g(table):
    for box, newtons in table.perceived_weight_n.items():
        assert newtons == pytest.approx(CHAPTER["perceived_weight_n"], rel=0.05), box


def test_between_subject_spread_is_of_the_chapters_order(table):
    for name, ratio in table.sd_ratios.items():
        assert 0.5 <= ratio <= 2.0, name


def test_every_bound_holds_and_the_table_prints(table, capsys):
    failed = [name for name, ok in table.checks().items() if not ok]
    assert not failed
    text = format_table(table)
    assert "All bounds hold." in text and "| medium | 0.5 |" in text
    assert all(v > 0 for v in table.performance.values())  # Fig. 12: the novel law rates positive


def test_command_prints_the_table_and_exits_0(capsys):
    assert main([]) == 0
    assert "Spearman rho" in capsys.readouterr().out
