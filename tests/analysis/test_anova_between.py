"""Between-subjects ANOVA against statsmodels anova_lm (typ 1/2/3) and pingouin.anova."""

from __future__ import annotations

import pingouin as pg
import pytest
import statsmodels.formula.api as smf
from statsmodels.stats.anova import anova_lm

from app.analysis import anova

from .conftest import close

# (dataset, dv, factors); one-way, two-way balanced, two-way unbalanced, three-way both.
DESIGNS = [
    ("anova", "Pain threshold", ["Hair color"]),
    ("anova2", "Yield", ["Blend", "Crop"]),
    ("anova2_unbalanced", "Scores", ["Diet", "Exercise"]),
    ("anova3", "Cholesterol", ["Sex", "Risk", "Drug"]),
    ("anova3_unbalanced", "Cholesterol", ["Sex", "Risk", "Drug"]),
]


def _statsmodels_table(df, dv, factors, typ):
    df = df.rename(columns={dv: "y", **{f: f"x{i}" for i, f in enumerate(factors)}})
    coding = ", Sum" if typ == 3 else ""
    rhs = " * ".join(f"C(x{i}{coding})" for i in range(len(factors)))
    table = anova_lm(smf.ols(f"y ~ {rhs}", df).fit(), typ=typ)
    return table.drop(index="Intercept", errors="ignore")


@pytest.mark.parametrize("typ", [1, 2, 3])
@pytest.mark.parametrize("name,dv,factors", DESIGNS, ids=[d[0] for d in DESIGNS])
def test_matches_statsmodels(pg_dataset, name, dv, factors, typ):
    df = pg_dataset(name)
    ref = _statsmodels_table(df, dv, factors, typ)
    res = anova(df, dv=dv, between=factors, ss_type=typ)
    assert res.design == "between"
    # statsmodels orders its terms as we do: main effects, then interactions by order.
    assert len(res.rows) == len(ref)
    for row, (_, r) in zip(res.rows, ref.iterrows()):
        close(row["ss"], r["sum_sq"])
        assert row["df"] == r["df"]
        if row["source"] == "Residual":
            assert row["F"] is None
            continue
        close(row["F"], r["F"])
        close(row["p"], r["PR(>F)"])
        close(row["np2"], row["ss"] / (row["ss"] + res.row("Residual")["ss"]))
    assert res.sources[-1] == "Residual"


def test_source_names_and_pingouin_effect_sizes(pg_dataset):
    df = pg_dataset("anova3_unbalanced")
    res = anova(df, dv="Cholesterol", between=["Sex", "Risk", "Drug"])
    assert res.sources == [
        "Sex",
        "Risk",
        "Drug",
        "Sex * Risk",
        "Sex * Drug",
        "Risk * Drug",
        "Sex * Risk * Drug",
        "Residual",
    ]
    ref = pg.anova(df, dv="Cholesterol", between=["Sex", "Risk", "Drug"], ss_type=2)
    for row, (_, r) in zip(res.rows, ref.iterrows()):
        close(row["ss"], r["SS"])
        if row["source"] != "Residual":
            close(row["np2"], r["np2"])
            close(row["ges"], row["np2"])  # every factor manipulated


def test_types_agree_when_balanced(pg_dataset):
    df = pg_dataset("anova2")
    tables = [anova(df, "Yield", between=["Blend", "Crop"], ss_type=t) for t in (1, 2, 3)]
    for rows in zip(*(t.rows for t in tables)):
        close([r["ss"] for r in rows], [rows[0]["ss"]] * 3)


def test_sequence_of_dicts_and_mapping_inputs(pg_dataset):
    df = pg_dataset("anova2_unbalanced")
    by_frame = anova(df, "Scores", between=["Diet", "Exercise"], ss_type=3)
    by_records = anova(df.to_dict("records"), "Scores", between=["Diet", "Exercise"], ss_type=3)
    by_columns = anova({c: df[c].tolist() for c in df}, "Scores", between=["Diet", "Exercise"], ss_type=3)
    assert by_frame.rows == by_records.rows == by_columns.rows


def test_subject_rows_are_averaged_first(pg_dataset):
    df = pg_dataset("anova")
    # Two trials per subject, +1 and -1 around the original value: their mean is the value.
    up = df.assign(**{"Pain threshold": df["Pain threshold"] + 1.0})
    down = df.assign(**{"Pain threshold": df["Pain threshold"] - 1.0})
    res = anova(
        up.to_dict("records") + down.to_dict("records"), "Pain threshold", between="Hair color", subject="Subject"
    )
    ref = anova(df, "Pain threshold", between="Hair color")
    close(res.row("Hair color")["F"], ref.row("Hair color")["F"])
    assert any("Averaged" in n for n in res.notes)


def test_empty_cell_and_no_replication_are_errors():
    data = {"a": ["x", "x", "y", "y"], "b": ["p", "q", "p", "p"], "v": [1.0, 2, 3, 4]}
    with pytest.raises(ValueError, match="every combination"):
        anova(data, "v", between=["a", "b"])
    data = {"a": ["x", "y", "z"], "v": [1.0, 2, 3]}
    with pytest.raises(ValueError, match="replication"):
        anova(data, "v", between="a")
