"""The report's figures as a reader sees them in Chromium: Figure 12's legend is legible."""

from __future__ import annotations

from app.experiments.models import Experiment
from app.reports.render import render_report
from tests.exports.helpers import fabricate_study, tiny_protocol

LEGEND_TEXT_JS = """() => {
  const figure = [...document.querySelectorAll("figure")]
    .find((f) => f.querySelector("figcaption").textContent.startsWith("Figure 12"));
  const legend = figure.querySelector("svg g[id^='legend']");
  return [...legend.querySelectorAll("g[id^='text']")].map((g) => {
    const box = g.getBoundingClientRect();
    return { height: box.height, width: box.width };
  });
}"""


def test_figure_12_legend_is_legible(database, new_context, shot):
    protocol = tiny_protocol()
    protocol["instruments"]["performance"] = {"criteria": ["motion", "safety", "stability"]}
    study = fabricate_study(database, protocol=protocol)
    with database.unit_of_work(write=False) as db:
        html = render_report(db, db.get(Experiment, study))
    page = new_context(viewport={"width": 1280, "height": 900}).new_page()
    page.set_content(html)
    labels = page.evaluate(LEGEND_TEXT_JS)
    assert len(labels) == 6  # 2 mass sets × 3 boxes
    # A label such as "(0.50, 0.03) large": its parentheses stand 0.89 em tall, 10.7 px at
    # 9 pt (12 px), against 7.1 px at the 6 pt of an unreadable legend.
    assert min(label["height"] for label in labels) >= 10, labels
    shot(page, "report")
