"""The report's stimulus-fidelity section: apparent against commanded per condition, the latency, the flagged trials."""

from __future__ import annotations

import re

import numpy as np
from sqlalchemy import select

from app.experiments.models import Experiment
from app.reports.render import render_report
from app.sessions.models import ExperimentSession, Trial
from tests.exports.helpers import fabricate_study, tiny_protocol

REASON = "apparent m1 0.62 kg is 24 % above the commanded 0.50 kg (limit 10 %)"


def _record(m1: float, *, scale: float, latency: float, flagged: bool = False) -> dict:
    return {
        "apparent_m1_kg": m1 * scale,
        "apparent_friction_n": 0.2943,
        "apparent_amplitude_kg": None,
        "apparent_rate_per_s": None,
        "commanded_m1_kg": m1,
        "commanded_friction_n": 0.2943,
        "latency_ms": latency,
        "tracking_rms": 0.0012,
        "late_samples": 1,
        "flagged": flagged,
        "reasons": [REASON] if flagged else [],
    }


def _check_all(database, experiment_id: int, *, leave_one_unchecked: bool = False) -> list[Trial]:
    """Give every trial a fidelity record: 2 % heavy, 3 ms latency; the first one flagged at 24 %."""
    with database.unit_of_work() as db:
        trials = list(
            db.scalars(
                select(Trial)
                .join(ExperimentSession)
                .where(ExperimentSession.experiment_id == experiment_id)
                .order_by(Trial.id)
            )
        )
        for i, t in enumerate(trials):
            m1 = t.condition["m1_kg"]
            if i == 0:
                t.fidelity = _record(m1, scale=1.24, latency=31.0, flagged=True)
            elif leave_one_unchecked and i == 1:
                t.fidelity = None
            else:
                t.fidelity = _record(m1, scale=1.02, latency=3.0)
        return [(t.slot, t.attempt, dict(t.condition)) for t in trials]


def _report(database, experiment_id: int, **kw) -> str:
    with database.unit_of_work(write=False) as db:
        return render_report(db, db.get(Experiment, experiment_id), **kw)


def _section(html: str) -> str:
    return re.search(r'<section id="stimulus-fidelity">.*?</section>', html, re.S).group(0)


def test_the_section_gives_apparent_against_commanded_per_condition(database):
    study = fabricate_study(database, signals=True)
    trials = _check_all(database, study)
    section = _section(_report(database, study))
    rows = re.findall(r"<tr><td>(\([^<]*\), \w+)</td>(.*?)</tr>", section.split('id="fidelity-conditions"')[1])
    assert rows, section
    first_condition = trials[0][2]
    for cond, cells in rows:
        values = re.findall(r"<td>(.*?)</td>", "<td>" + cells.removeprefix("<td>"))
        checked, flagged, m1, apparent = values[0], values[1], float(values[2]), values[3]
        heavy = cond.startswith(f"({first_condition['m1_kg']:.2f}, {first_condition['m2_kg']:.2f})") and cond.endswith(
            first_condition["size"]
        )
        # the mean apparent m1 is 2 % over the commanded, and the mis-rendered trial pulls its condition up
        mean = float(apparent.split()[0])
        assert int(flagged) == (1 if heavy else 0), cond
        assert mean > m1 * 1.02 if heavy else abs(mean - m1 * 1.02) < 0.006, (cond, apparent)
        assert int(checked) >= 1
    assert "<svg" in section and "Figure F1." in section


def test_the_flagged_trials_are_listed_with_their_reasons_and_the_latency_summarised(database):
    study = fabricate_study(database, signals=True)
    trials = _check_all(database, study)
    section = _section(_report(database, study))
    flagged = re.search(r'<table class="apa" id="fidelity-flagged">.*?</table>', section, re.S).group(0)
    body = re.findall(r"<tr><td>(.*?)</td><td>(.*?)</td><td>(.*?)</td><td>(.*?)</td><td>(.*?)</td></tr>", flagged)
    slot, attempt, _ = trials[0]
    assert body == [(body[0][0], str(slot + 1), str(attempt), body[0][3], REASON)]
    n = len(trials)
    latency = re.search(r'<p id="fidelity-latency">(.*?)</p>', section).group(1)
    p95 = np.percentile([31.0] + [3.0] * (n - 1), 95)
    assert latency == (
        f"Latency over {n} trials: median 3.0 ms, 95th percentile {p95:.1f} ms, maximum 31.0 ms; 1 over the limit."
    )
    assert (
        f"{n} of the {n} analysed trial attempts with stored samples were checked; 1 was flagged and is included in the analysis."
        in section
    )


def test_leaving_the_flagged_trials_out_says_so_in_the_section_and_the_method(database):
    study = fabricate_study(database, signals=True)
    _check_all(database, study, leave_one_unchecked=True)
    html = _report(database, study, exclude_flagged=True)
    assert "1 trial flagged by the stimulus-fidelity check was left out." in html
    section = _section(html)
    assert "1 was flagged and left out of the analysis." in section
    assert "(1 without a record yet: <code>assistlab fidelity Study</code> checks them)" in section


def test_an_experiment_without_fidelity_records_says_none_were_checked(database):
    study = fabricate_study(database, signals=True)
    section = _section(_report(database, study))
    assert "0 of " in section and "were checked" in section and "<svg" not in section
    assert 'id="fidelity-flagged"' not in section


def test_an_exponential_law_gets_its_decay_commanded_and_apparent(database):
    laws = [{"kind": "exponential", "label": "1.a", "final": 0.5, "amplitude": 6.0, "rate": 6.0, "m2": 0.03}]
    study = fabricate_study(database, protocol=tiny_protocol(mass_conditions=laws), signals=True)
    with database.unit_of_work() as db:
        for t in db.scalars(select(Trial).join(ExperimentSession).where(ExperimentSession.experiment_id == study)):
            t.fidelity = {
                **_record(0.5, scale=1.0, latency=2.0),
                "apparent_amplitude_kg": 5.7,
                "apparent_rate_per_s": 6.3,
            }
    section = _section(_report(database, study))
    decays = re.search(r'<table class="apa" id="fidelity-decays">.*?</table>', section, re.S).group(0)
    rows = re.findall(r"<tr><td>(.*?)</td><td>(.*?)</td><td>(.*?)</td><td>(.*?)</td><td>(.*?)</td></tr>", decays)
    assert {r[0] for r in rows} == {"1.a, large", "1.a, medium", "1.a, small"}
    assert all(r[1:] == ("6.00", "5.70 (0.00)", "6.00", "6.30 (0.00)") for r in rows), rows
