"""No error variance gives null statistics; fixed statistics defects (each failed before its fix)."""

from __future__ import annotations

import math

import pytest

from app.analysis import (
    ERROR_VARIANCE_RTOL,
    adjust_pvalues,
    anova,
    fit_psychometric,
    force_excess,
    force_excess_summary,
)

from .conftest import close


def _within(values):
    """10 subjects x 3 sizes; ``values(subject, size_index)`` gives the cell."""
    return [
        {"subject": f"s{s}", "size": size, "value": values(s, j)} for s in range(10) for j, size in enumerate("LMS")
    ]


@pytest.mark.parametrize(
    "values",
    [
        lambda s, j: 0.05,  # every subject gives the same value in every cell
        lambda s, j: 0.05 + 0.01 * j,  # a size effect with no error at all
        lambda s, j: 0.05 + 0.01 * s + 0.02 * j + 1e-9 * ((s * 7 + j * 3) % 5),  # negligible error
    ],
)
def test_randomized_block_without_error_variance_reports_null_not_inf(values):
    res = anova(_within(values), dv="value", within="size", subject="subject")
    for source in ("size", "subject"):
        row = res.row(source)
        assert row["F"] is None and row["p"] is None and row["np2"] is None
    assert res.row("size")["ges"] is None and res.row("size")["p_gg"] is None
    assert any("no error variance" in n for n in res.notes)


def test_small_but_real_error_still_tests():
    res = anova(
        _within(lambda s, j: 0.05 + 0.02 * j + 1e-4 * ((s * 7 + j * 3) % 5)),
        dv="value",
        within="size",
        subject="subject",
    )
    assert res.row("size")["F"] > 1e3 and math.isfinite(res.row("size")["F"])
    assert not any("no error variance" in n for n in res.notes)


@pytest.mark.parametrize("offset", [0.0, 1e-12])
def test_between_design_without_error_variance(offset):
    data = {"group": ["a"] * 4 + ["b"] * 4, "y": [1.0] * 4 + [2.0] * 3 + [2.0 + offset]}
    res = anova(data, dv="y", between="group")
    row = res.row("group")
    assert row["F"] is None and row["p"] is None and row["np2"] is None
    assert "no error variance" in res.notes[-1]
    assert ERROR_VARIANCE_RTOL == 1e-10


def test_huynh_feldt_with_two_subjects_is_not_one():
    # 2 subjects x 3 levels: N - 1 = 1 <= d * GG, the HF estimator is undefined.
    data = _within(lambda s, j: [1.0, 2.5, 2.0][j] + [0.0, 0.3][s % 2] * j + 0.1 * s)[:6]
    res = anova(data, dv="value", within="size", subject="subject")
    row = res.row("size")
    assert row["eps_hf"] == pytest.approx(row["eps_gg"]) and row["eps_hf"] < 1.0


def test_holm_does_not_count_a_missing_p_value_as_a_test():
    # R: p.adjust(c(0.01, NA, 0.04), "holm") gives 0.02 NA 0.04.
    out = adjust_pvalues([0.01, float("nan"), 0.04], "holm")
    assert out[0] == pytest.approx(0.02) and math.isnan(out[1]) and out[2] == pytest.approx(0.04)


def test_benjamini_hochberg_matches_r():
    # R: p.adjust(c(0.01, 0.02, 0.03, 0.04, 0.05), "BH") is 0.05 everywhere.
    close(adjust_pvalues([0.01, 0.02, 0.03, 0.04, 0.05], "bh"), [0.05] * 5, rtol=1e-12)
    close(adjust_pvalues([0.001, 0.01, 0.04], "bh"), [0.003, 0.015, 0.04], rtol=1e-12)


def test_perfect_separation_reports_no_slope_instead_of_minus_inf():
    fit = fit_psychometric([0.01, 0.02, 0.03, 0.04], [0, 0, 10, 10], [10] * 4, n_boot=0)
    assert fit.status == "separated" and fit.slope is None and fit.jnd is None


def test_force_excess_summary_averages_both_sides_over_the_same_subjects():
    cond = {"m1_kg": 0.5, "m2_kg": 0.03, "size": "L"}
    records = []
    for subject, plf, weight in (("s1", 2.0, 0.005), ("s2", 3.0, None), ("s3", 2.5, 0.007)):
        records.append({"subject": subject, **cond, "measure": "peak_load_force", "value": plf})
        records.append(
            {
                "subject": subject,
                **cond,
                "measure": "perceived_weight",
                "value": weight,
                "censored": None if weight is not None else "below",
            }
        )
    (row,) = force_excess_summary(force_excess(records))
    assert row["n"] == 2 and row["n_censored"] == 1
    close(row["plf_N"], 2.25)  # s1 and s3 only: s2's PLF has no perceived weight to pair with
    close(row["excess_N"], row["plf_N"] - row["perceived_N"], rtol=1e-12)
    close(row["perceived_N"], 0.006 * 9.81)
