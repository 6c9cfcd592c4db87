"""APA formatting helpers."""

from __future__ import annotations

import pytest

from app.analysis import format_chi2, format_f, format_m_sd, format_p, format_t


@pytest.mark.parametrize(
    "p,text",
    [
        (0.662, "p = .662"),
        (0.0004, "p < .001"),
        (0.001, "p = .001"),
        (0.04951, "p = .050"),
        (0.99999, "p > .999"),
        (None, "p = n/a"),
        (float("nan"), "p = n/a"),
    ],
)
def test_format_p(p, text):
    assert format_p(p) == text


def test_format_f_uncorrected_when_epsilon_is_one():
    row = dict(source="size", F=0.4213, df=2, df_error=18, p=0.6624, np2=0.0447, eps_gg=1.0, p_gg=0.6624)
    assert format_f(row) == "F(2, 18) = 0.42, p = .662, η²p = .04"


def test_format_f_shows_greenhouse_geisser_df():
    row = dict(
        source="time", F=5.2, df=3, df_error=24, p=0.0066, np2=0.394, eps_gg=0.61, p_gg=0.0234, eps_hf=0.72, p_hf=0.017
    )
    assert format_f(row) == "F(1.83, 14.64) = 5.20, p = .023, η²p = .39"
    assert format_f(row, correction="hf") == "F(2.16, 17.28) = 5.20, p = .017, η²p = .39"
    assert format_f(row, correction=None) == "F(3, 24) = 5.20, p = .007, η²p = .39"


def test_format_f_from_a_real_table():
    from app.analysis import anova

    data = {"subject": [1, 1, 2, 2, 3, 3], "size": ["L", "S"] * 3, "score": [3.0, 2.0, 4.0, 2.5, 3.5, 3.0]}
    text = format_f(anova(data, "score", within="size", subject="subject").row("size"))
    assert text.startswith("F(1, 2) = ")
    with pytest.raises(ValueError, match="no F test"):
        format_f({"source": "Residual", "F": None, "df": 5, "df_error": None})


def test_format_m_sd():
    assert format_m_sd(2.6, 0.12) == "2.60 (0.12)"
    assert format_m_sd(2.0, 0.0, signed=True) == "+2.00 (0.00)"
    assert format_m_sd(-0.1667, 0.9832, signed=True) == "-0.17 (0.98)"
    assert format_m_sd(2.91312, 0.13071, digits=4) == "2.9131 (0.1307)"
    assert format_m_sd(1.0, None) == "1.00 (–)"
    assert format_m_sd(-0.001, 0.5) == "0.00 (0.50)"


def test_format_t_and_chi2():
    assert format_t(2.3141, 9, 0.0459) == "t(9) = 2.31, p = .046"
    assert format_chi2(2.3333, 2, 0.3114, 0.10606) == "χ²(2) = 2.33, p = .311, W = .11"
