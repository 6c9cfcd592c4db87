"""What the report says in words and numbers: significant digits, factor names, what a
figure leaves out, captions by trial number."""

from __future__ import annotations

import re

from app.experiments.models import Experiment
from app.reports.render import render_report
from tests.exports import helpers
from tests.exports.helpers import fabricate_study, tiny_protocol


def crossed_protocol() -> dict:
    """m1 {0.5, 2} × m2 {0.03, 0.09} × 3 boxes: the m1 and m2 factors of Experiment 1."""
    masses = [{"kind": "constant", "m1": m1, "m2": m2} for m1 in (0.5, 2.0) for m2 in (0.03, 0.09)]
    return tiny_protocol(mass_conditions=masses)


def report(database, experiment_id: int) -> str:
    with database.unit_of_work(write=False) as db:
        return render_report(db, db.get(Experiment, experiment_id))


def anova_rows(html: str) -> list[dict[str, str]]:
    keys = ("source", "ss", "df", "ms", "F")
    out = []
    for table in re.findall(r'<caption><span class="table-number">ANOVA.*?</table>', html, re.S):
        for row in re.findall(r"<tr><td>(.*?)</tr>", table, re.S):
            cells = re.split(r"</td><td>", row.removesuffix("</td>"))
            out.append(dict(zip(keys, cells)))
    return out


def test_sums_of_squares_keep_their_significant_digits(database):
    # Metrics in the thousandths of a newton: SS and MS of order 1e-6 beside an F in the hundreds.
    study = fabricate_study(database, protocol=crossed_protocol(), metric_scale=1e-3)
    rows = anova_rows(report(database, study))
    tested = [r for r in rows if r["F"] not in ("–", "") and float(r["F"]) > 10]
    assert tested, rows
    for r in tested:
        for column in ("ss", "ms"):
            assert re.fullmatch(r"0\.0*[1-9]\d{2,}|[1-9][\d.]*", r[column]), (column, r)
            assert float(r[column].replace("\u2212", "-")) > 0, r


def test_factors_are_named_in_words(database):
    study = fabricate_study(database, protocol=crossed_protocol())
    html = report(database, study)
    assert "m1_kg" not in html and "m2_kg" not in html and " * " not in html
    sources = [r["source"] for r in anova_rows(html)]
    assert "mass m1 × mass m2 × box size" in sources, sources
    assert re.search(r"<h3>Peak load force \(N\): mass m1 × mass m2 × box size \(repeated measures\)</h3>", html)


def test_masses_read_as_everywhere_else(database):
    study = fabricate_study(database)
    html = report(database, study)
    assert "(0.50, 0.03)" in html and "(2.00, 0.09)" in html
    assert "0.10, 0.09, 0.08" in html  # the references of the series
    assert "(0.5, 0.03)" not in html


def test_figure_8_says_which_cells_it_leaves_out(database, monkeypatch):
    original = helpers.series_answers

    def all_lighter_for_the_heavy_set(subject_index, condition, refs_desc):
        if condition["m1_kg"] == 2.0 and condition["size"] == "small":
            return [{"kind": "weight_judgement", "reference_kg": r, "judgement": "lighter"} for r in refs_desc]
        return original(subject_index, condition, refs_desc)

    monkeypatch.setattr(helpers, "series_answers", all_lighter_for_the_heavy_set)
    study = fabricate_study(database)
    html = report(database, study)
    caption = re.search(r"<figcaption>Figure 8\..*?</figcaption>", html, re.S).group(0)
    assert "Not drawn, every perceived weight censored: (2.00, 0.09) small." in caption


def test_trajectory_captions_use_trial_numbers(database):
    study = fabricate_study(database, signals=True)
    html = report(database, study)
    captions = re.findall(r"<figcaption>Figure 9\.\d+\. (.*?)</figcaption>", html)
    assert captions
    for caption in captions:
        assert re.match(r"Subject S\d\d, trial \d+ \(attempt \d+\), \(\d\.\d\d, \d\.\d\d\), \w+ box", caption), caption
