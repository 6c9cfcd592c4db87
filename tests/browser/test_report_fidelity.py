"""The report's stimulus-fidelity section as a reader sees it in Chromium: the figure and the flagged trials."""

from __future__ import annotations

from sqlalchemy import select

from app.experiments.models import Experiment
from app.reports.render import render_report
from app.sessions.models import ExperimentSession, Trial
from sim_backend import AssistParams, ConstantMass, VirtualSubject, estimate_fidelity, simulate
from tests.exports.helpers import fabricate_study

FIGURE_JS = """() => {
  const section = document.querySelector("#stimulus-fidelity");
  const box = section.querySelector("figure svg").getBoundingClientRect();
  const flagged = [...section.querySelectorAll("#fidelity-flagged tbody tr")].map((r) => r.textContent);
  return { width: box.width, height: box.height, flagged };
}"""


def test_the_fidelity_section_shows_its_figure_and_flagged_trials(database, new_context, shot):
    study = fabricate_study(database, n_subjects=4, signals=True)
    with database.unit_of_work() as db:  # the estimator on a simulated trial of each condition
        trials = db.scalars(
            select(Trial).join(ExperimentSession).where(ExperimentSession.experiment_id == study).order_by(Trial.id)
        ).all()
        for i, t in enumerate(trials):
            c = t.condition
            params = AssistParams(m2=c["m2_kg"])
            res = simulate(params, ConstantMass(c["m1_kg"]), VirtualSubject(i % 5, box=c["size"]), 5.0)
            # every seventh trial rendered for a mass 25 % off the commanded one
            commanded = ConstantMass(c["m1_kg"] * (0.8 if i % 7 == 3 else 1.0))
            t.fidelity = estimate_fidelity(res, params, commanded, loop_counts={"misses": i % 3}).to_dict()
    with database.unit_of_work(write=False) as db:
        html = render_report(db, db.get(Experiment, study))
    page = new_context(viewport={"width": 1280, "height": 900}).new_page()
    page.set_content(html)
    page.locator("#stimulus-fidelity").scroll_into_view_if_needed()
    seen = page.evaluate(FIGURE_JS)
    assert seen["width"] > 500 and seen["height"] > 150, seen
    assert len(seen["flagged"]) == sum(1 for i in range(len(trials)) if i % 7 == 3)
    assert all("above the commanded" in row for row in seen["flagged"])
    section = page.locator("#stimulus-fidelity")
    section.screenshot(path=str(shot(page, "report")).replace("report.png", "fidelity-section.png"))
