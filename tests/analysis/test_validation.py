"""Bad input gives a ValueError that names the column and the rule."""

from __future__ import annotations

import pytest

from app.analysis import anova, friedman

DATA = {
    "subject": [1, 1, 1, 2, 2, 2, 3, 3, 3],
    "size": ["L", "M", "S"] * 3,
    "group": ["a"] * 3 + ["b"] * 3 + ["a"] * 3,
    "score": [3.0, 2.0, 2.5, 4.0, 2.5, 3.0, 3.5, 3.0, 2.0],
}


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(dv="force", within="size", subject="subject"), "column 'force' not found"),
        (dict(dv="score", within="size"), "needs subject="),
        (dict(dv="score"), "at least one factor"),
        (dict(dv="score", within="size", subject="subject", ss_type=4), "ss_type must be 1, 2 or 3"),
        (dict(dv="score", within=["size", "size"], subject="subject"), "lists a column twice"),
        (dict(dv="score", within="size", between="size", subject="subject"), "both a between"),
        (dict(dv="score", within="size", between="group", subject="subject", ss_type=3), "type 2"),
        (dict(dv="score", within="score", subject="subject"), "also listed as a factor"),
        (dict(dv="score", within="size", subject="size"), "also the dv or a factor"),
        (
            dict(dv="score", within=["size"], between=["group", "subject"], subject="subject"),
            "subject column 'subject' is also",
        ),
    ],
)
def test_anova_argument_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        anova(DATA, **kwargs)


def test_non_numeric_dv_names_column_and_row():
    data = dict(DATA, score=[3.0, "high", 2.5, 4.0, 2.5, 3.0, 3.5, 3.0, 2.0])
    with pytest.raises(ValueError, match=r"column 'score' \(dv\) must be numeric; row 1"):
        anova(data, dv="score", within="size", subject="subject")


def test_one_level_factor():
    data = dict(DATA, size=["L"] * 9)
    with pytest.raises(ValueError, match="within factor 'size' needs at least 2 levels"):
        anova(data, dv="score", within="size", subject="subject")
    with pytest.raises(ValueError, match="between factor 'size' needs at least 2 levels"):
        anova(data, dv="score", between="size")


def test_missing_factor_value_and_missing_key_in_records():
    data = dict(DATA, size=["L", None, "S"] * 3)
    with pytest.raises(ValueError, match="column 'size' has a missing value"):
        anova(data, dv="score", within="size", subject="subject")
    records = [dict(subject=1, size="L", score=1.0), dict(subject=1, score=2.0)]
    with pytest.raises(ValueError, match="column 'size' missing from row 1"):
        anova(records, dv="score", within="size", subject="subject")


def test_unequal_columns_and_bad_container():
    with pytest.raises(ValueError, match="different lengths"):
        anova(dict(DATA, score=[1.0, 2.0]), dv="score", within="size", subject="subject")
    with pytest.raises(ValueError, match="mapping of column name"):
        anova(42, dv="score", within="size", subject="subject")


def test_missing_dv_rows_are_dropped_with_a_note():
    data = dict(
        DATA,
        score=[
            3.0,
            None,
            2.5,
            4.0,
            2.5,
            3.0,
            3.5,
            3.0,
            2.0,
        ],
        subject=DATA["subject"],
    )
    res = anova(data, dv="score", within="size", subject="subject")
    assert res.n_subjects == 2
    assert any("Dropped 1 row(s) with a missing 'score'" in n for n in res.notes)
    assert any("1 (missing M)" in n for n in res.notes)


def test_too_few_subjects():
    data = {k: v[:3] for k, v in DATA.items()}
    with pytest.raises(ValueError, match="more complete subjects"):
        anova(data, dv="score", within="size", subject="subject")
    with pytest.raises(ValueError, match="at least 2 complete subjects"):
        friedman(data, dv="score", within="size", subject="subject")


def test_infinite_dv():
    data = dict(DATA, score=[float("inf")] + DATA["score"][1:])
    with pytest.raises(ValueError, match="must be finite"):
        anova(data, dv="score", within="size", subject="subject")


def test_mauchly_not_reported_with_fewer_subjects_than_contrasts():
    data = {
        "subject": [s for s in range(3) for _ in range(4)],
        "time": ["t1", "t2", "t3", "t4"] * 3,
        "score": [1.0, 2.5, 2.0, 4.0, 2.0, 2.0, 3.5, 3.0, 1.5, 3.0, 2.5, 5.0],
    }
    res = anova(data, dv="score", within="time", subject="subject")
    row = res.row("time")
    assert row["mauchly_w"] is None and row["eps_gg"] is not None
    assert any("Mauchly's test needs" in n for n in res.notes)
