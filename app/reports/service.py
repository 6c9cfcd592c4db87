"""The chapter's analysis of stored data: summaries, Tables 2-7, Fig. 8 and 12, and the ANOVAs.

``analyze_records`` works on observations (see ``app.exports.records``) and calls only
``app.analysis``; ``analyze`` loads them from the database first. The report, the
``analyze --json`` command and the API all show the numbers computed here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.analysis import (
    anova,
    compare_experiments,
    criterion_scores,
    describe,
    force_excess,
    force_excess_summary,
    format_f,
    maneuverability_table,
    measure_table,
    perceived_weight_table,
    within_design,
)
from app.experiments.models import Experiment
from app.exports import adaptive
from app.exports import optimize as opt
from app.exports import records as rec
from app.protocols import Protocol
from app.sessions import fidelity
from app.sessions.models import ExperimentSession, Trial

#: Tables 3-5 (and 6-7 after the novel control).
MOTION_MEASURES = ("peak_load_force", "peak_velocity", "peak_acceleration")
MEASURE_TITLES = {
    "peak_load_force": "Peak load force (N)",
    "peak_velocity": "Peak velocity (m/s)",
    "peak_acceleration": "Peak acceleration (m/s²)",
    "maneuverability": "Maneuverability (−2 … +2)",
    "perceived_weight_kg": "Perceived weight (kg)",
    "performance": "Performance (−3 … +3)",
}
SUMMARY_KEYS = ("measure", "criterion", "m1_kg", "m2_kg", "mass_law", "size", "n", "mean", "sd", "n_censored")
FACTORS = ("mass_law", "m1_kg", "m2_kg", "size")


@dataclass
class Analysis:
    """Everything the report shows, as plain data (``as_json()`` for ``analyze --json``)."""

    experiment: dict[str, Any]
    n_subjects: int
    n_observations: int
    summaries: list[dict[str, Any]]
    anovas: list[dict[str, Any]]
    maneuverability: dict[str, Any] | None
    perceived_weight: list[dict[str, Any]]
    measures: dict[str, list[dict[str, Any]]]
    criterion_scores: list[dict[str, Any]]
    force_excess: list[dict[str, Any]]
    comparison: dict[str, Any] | None = None
    notes: list[str] = field(default_factory=list)
    #: Adaptive protocols: ``{"method", "comparison", "rows", "summary", "notes"}`` (see `psychometrics`).
    psychometrics: dict[str, Any] | None = None
    #: Optimize protocols: ``{"law", "parameters", "searches", "confirmation", "notes"}`` (see `optimization`).
    optimization: dict[str, Any] | None = None
    #: The replayed searches the report draws (the model's surfaces); not in ``as_json``.
    optimize_searches: list[opt.BoxSearch] = field(default_factory=list, repr=False)

    def as_json(self) -> dict[str, Any]:
        return _clean(
            {
                "experiment": self.experiment,
                "n_subjects": self.n_subjects,
                "n_observations": self.n_observations,
                "summaries": self.summaries,
                "anovas": self.anovas,
                "maneuverability": self.maneuverability,
                "perceived_weight": self.perceived_weight,
                "measures": self.measures,
                "criterion_scores": self.criterion_scores,
                "force_excess": self.force_excess,
                "comparison": self.comparison,
                "psychometrics": self.psychometrics,
                "optimization": self.optimization,
                "notes": self.notes,
            }
        )


def _clean(value: Any) -> Any:
    """JSON-safe: NaN and infinities become None, tuples lists, numpy scalars floats."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, bool) or value is None or isinstance(value, (str, int)):
        return value
    try:
        x = float(value)
    except (TypeError, ValueError):
        return str(value)
    return x if math.isfinite(x) else None


#: The measures that mark a trial of an optimize protocol (a search trial or a confirmation arm).
OPTIMIZE_TRIAL_MEASURES = ("optimize_proposal", "optimize_arm")


def _trial_of(o: dict[str, Any]) -> tuple:
    return (o["subject"], o["session"], o["trial"], o["attempt"])


def _run_anova(
    name: str,
    records: list[dict[str, Any]],
    *,
    dv_measure: str,
    within: list[str],
    design: str,
    extra_notes: list[str] | None = None,
) -> dict[str, Any]:
    out: dict[str, Any] = {
        "name": name,
        "measure": dv_measure,
        "design": design,
        "within": within,
        "subject": "subject",
        "rows": [],
        "notes": list(extra_notes or []),
        "apa": {},
        "error": None,
    }
    data = [{"subject": r["subject"], **{k: r.get(k) for k in within}, "value": r["value"]} for r in records]
    try:
        res = anova(data, dv="value", within=within, subject="subject")
    except ValueError as exc:
        out["error"] = str(exc)
        return out
    out["rows"] = [dict(row) for row in res.rows]
    out["notes"] += list(res.notes)
    for row in res.rows:
        try:
            out["apa"][row["source"]] = format_f(row)
        except ValueError:  # no F test in this row (e.g. a subject row without error df)
            pass
    return out


def analyze_records(
    observations: list[dict[str, Any]],
    *,
    experiment: dict[str, Any],
    compare: tuple[dict[str, Any], list[dict[str, Any]], Protocol, Protocol] | None = None,
) -> Analysis:
    """Run the chapter's analysis on observations.

    ``compare``: ``(other experiment, its observations, this protocol, its protocol)``;
    when one experiment has mass sets and the other exponential laws, Tables 6-7 get the
    change from the sets (Experiment 1) to the laws (Experiment 2) with a paired t test
    over the subjects (by code) in both.
    """
    obs = [o for o in observations if o["measure"] != "weight_judgement"]
    by_measure: dict[str, list[dict[str, Any]]] = {}
    for o in obs:
        by_measure.setdefault(o["measure"], []).append(o)
    subjects = sorted({o["subject"] for o in observations})
    keys = ("measure", "criterion", "m1_kg", "m2_kg", "mass_law", "size")
    censored: dict[tuple, int] = {}
    for o in by_measure.get("perceived_weight_kg", []):
        if o["value"] is None:
            key = tuple(o.get(k) for k in keys)
            censored[key] = censored.get(key, 0) + 1
    summaries = []
    for measure in sorted(by_measure):
        for row in describe(by_measure[measure], by=list(keys)):
            row["n_censored"] = censored.get(tuple(row[k] for k in keys), 0)
            summaries.append({k: row[k] for k in SUMMARY_KEYS})

    notes: list[str] = []
    # An optimize trial's setting is the subject's own: the Assist optimization section
    # analyses those trials; the chapter's tables and ANOVAs take only the others.
    searched = {_trial_of(o) for o in obs if o["measure"] in OPTIMIZE_TRIAL_MEASURES}
    if searched:
        by_measure = {}
        for o in obs:
            if _trial_of(o) not in searched:
                by_measure.setdefault(o["measure"], []).append(o)
        notes.append(
            f"{len(searched)} optimize trial(s) are analysed under optimization, not in the chapter's tables and ANOVAs."
        )
    man = [o for o in by_measure.get("maneuverability", []) if o["mass_law"] == "constant"]
    maneuverability = None
    if man:
        table = maneuverability_table(man)
        maneuverability = {
            "rows": table.rows,
            "optimum": {k: [list(v) for v in vs] for k, vs in table.optimum.items()},
            "positive": {k: [list(v) for v in vs] for k, vs in table.positive.items()},
            "negative": {k: [list(v) for v in vs] for k, vs in table.negative.items()},
        }
    weights = by_measure.get("perceived_weight_kg", [])
    perceived = perceived_weight_table(weights) if weights else []
    measures = {m: measure_table(by_measure[m], m) for m in MOTION_MEASURES if m in by_measure}
    perf = by_measure.get("performance", [])
    scores = criterion_scores(perf) if perf else []
    excess_rows = (
        force_excess(by_measure.get("peak_load_force", []) + weights, weight_measure="perceived_weight_kg")
        if weights
        else []
    )
    cond_keys = [k for k in FACTORS if any(r.get(k) is not None for r in excess_rows)]
    # Both sides over the same (uncensored) subjects.
    excess = force_excess_summary(excess_rows, by=cond_keys) if excess_rows else []

    anovas = []
    uncensored = [o for o in weights if o["value"] is not None]
    if uncensored:
        n_cens = len(weights) - len(uncensored)
        notes = [f"{n_cens} censored perceived weight(s) (outside the references) left out."] if n_cens else []
        anovas.append(
            _run_anova(
                "Perceived weight: size × subject (randomized block)",
                uncensored,
                dv_measure="perceived_weight_kg",
                within=["size"],
                design="randomized block",
                extra_notes=notes,
            )
        )
    for m in MOTION_MEASURES:
        rows, within = within_design([o for o in by_measure.get(m, []) if o["value"] is not None])
        if rows and within:
            anovas.append(
                _run_anova(
                    f"{MEASURE_TITLES[m]}: {' × '.join(within)} (repeated measures)",
                    rows,
                    dv_measure=m,
                    within=within,
                    design="repeated measures",
                )
            )
    comparison = None
    if compare is not None:
        comparison = _comparison(experiment, obs, *compare)
    return Analysis(
        experiment=experiment,
        n_subjects=len(subjects),
        n_observations=len(observations),
        summaries=summaries,
        anovas=anovas,
        maneuverability=maneuverability,
        perceived_weight=perceived,
        measures=measures,
        criterion_scores=scores,
        force_excess=excess,
        comparison=comparison,
        notes=notes,
    )


def _mean(values: list[float]) -> float | None:
    return sum(values) / len(values) if values else None


def _comparison(
    experiment: dict[str, Any],
    obs: list[dict[str, Any]],
    other: dict[str, Any],
    other_obs: list[dict[str, Any]],
    protocol: Protocol,
    other_protocol: Protocol,
) -> dict[str, Any]:
    def laws(p: Protocol):
        return [m for m in p.mass_conditions if m.kind == "exponential"]

    if laws(protocol) and not laws(other_protocol):
        exp1, exp2, p1, p2 = (other, other_obs, other_protocol), (experiment, obs, protocol), other_protocol, protocol
    elif laws(other_protocol) and not laws(protocol):
        exp1, exp2, p1, p2 = (experiment, obs, protocol), (other, other_obs, other_protocol), protocol, other_protocol
    else:
        return {
            "error": "a comparison needs one experiment with mass sets and one with exponential m1 laws",
            "experiment1": None,
            "experiment2": None,
            "tables": {},
        }
    sets = {(m.m1, m.m2) for m in p1.mass_conditions if m.kind == "constant"}
    pairs = [
        ((law.final, law.m2), law.name)
        for law in laws(p2)
        if any(math.isclose(law.final, a) and math.isclose(law.m2, b) for a, b in sets)
    ]
    tables = {}
    for m in MOTION_MEASURES:
        tables[m] = compare_experiments(exp1[1], exp2[1], m, pairs)
    return {
        "experiment1": exp1[0],
        "experiment2": exp2[0],
        "pairs": [[list(a), b] for a, b in pairs],
        "tables": tables,
        "error": None if pairs else "no exponential law ends at one of the mass sets",
    }


def experiment_summary(
    db: Session, experiment: Experiment, *, include_pilots: bool = False, exclude_flagged: bool = False
) -> dict[str, Any]:
    """Id, name, the attempts by state (what the analysis used and what it left out), the
    pilot sessions (left out unless ``include_pilots``), and the completed attempts the
    stimulus-fidelity check flagged (``attempts["flagged"]``: left out with ``exclude_flagged``)."""
    stmt = (
        select(Trial.state, Trial.superseded, func.count())
        .join(ExperimentSession, ExperimentSession.id == Trial.session_id)
        .where(ExperimentSession.experiment_id == experiment.id)
    )
    if not include_pilots:
        stmt = stmt.where(ExperimentSession.pilot.is_(False))
    rows = db.execute(stmt.group_by(Trial.state, Trial.superseded)).all()
    pilots = db.scalar(
        select(func.count()).where(ExperimentSession.experiment_id == experiment.id, ExperimentSession.pilot.is_(True))
    )
    attempts = {"analysed": 0, "superseded": 0, "faulted": 0, "skipped": 0, "incomplete": 0, "flagged": 0}
    for state, superseded, n in rows:
        if superseded:
            attempts["superseded"] += n
        elif state == "complete":
            attempts["analysed"] += n
        elif state == "faulted":
            attempts["faulted"] += n
        elif state == "skipped":
            attempts["skipped"] += n
        else:
            attempts["incomplete"] += n
    flagged = sum(1 for f in analysed_fidelity(db, experiment.id, include_pilots=include_pilots) if rec.is_flagged(f))
    attempts["flagged"] = flagged
    if exclude_flagged:
        attempts["analysed"] -= flagged
    return {
        "id": experiment.id,
        "name": experiment.name,
        "attempts": attempts,
        "pilot_sessions": pilots or 0,
        "pilots_included": include_pilots,
        "flagged_excluded": exclude_flagged,
    }


def analysed_fidelity(db: Session, experiment_id: int, *, include_pilots: bool = False) -> list[dict[str, Any] | None]:
    """The fidelity records of the experiment's analysed attempts (complete, not superseded)."""
    stmt = (
        select(Trial.fidelity)
        .join(ExperimentSession, ExperimentSession.id == Trial.session_id)
        .where(
            ExperimentSession.experiment_id == experiment_id,
            Trial.state == "complete",
            Trial.superseded.is_(False),
            Trial.fidelity.is_not(None),
        )
    )
    if not include_pilots:
        stmt = stmt.where(ExperimentSession.pilot.is_(False))
    return list(db.scalars(stmt))


def psychometrics(
    db: Session, experiment: Experiment, protocol: Protocol, *, include_pilots: bool = False
) -> dict[str, Any] | None:
    """An adaptive protocol's psychometric rows: one per subject × condition, and the cohort summary.

    ``rows``: `app.exports.adaptive.run_row` of each subject's run of each condition (the
    pooled fit's PSE, JND, Weber fraction, their intervals, lapse, status, trial counts,
    the tracks' thresholds, the 25/75 % reversal estimate, the order bias of rendered
    comparisons, and the trials the report draws). None without an adaptive instrument.
    """
    method = protocol.instruments.adaptive_method
    if method is None:
        return None
    rows: list[dict[str, Any]] = []
    notes: list[str] = []
    for data in rec.iter_sessions(db, experiment, include_pilots=include_pilots):
        runs, problems = adaptive.condition_runs(protocol, data)
        notes.extend(problems)
        rows.extend(adaptive.run_row(protocol, data.subject.code, key, run) for key, run in runs)
    return {
        "method": method,
        "comparison": protocol.instruments.adaptive.comparison.kind,  # type: ignore[union-attr]
        "rows": rows,
        "summary": adaptive.cohort_summary(rows, protocol),
        "notes": notes,
    }


def optimization(
    db: Session, experiment: Experiment, protocol: Protocol, *, include_pilots: bool = False
) -> tuple[dict[str, Any] | None, list[opt.BoxSearch]]:
    """An optimize protocol's searches, one per subject × box, and the confirmation test per box.

    Returns
    -------
    (block, searches)
        ``block``: ``law``, ``parameters`` (the searched ranges), ``fixed`` (the
        parameters held fixed), ``compare_with``, ``searches``
        (`app.exports.optimize.search_row` of each), ``confirmation``
        (`app.exports.optimize.confirmation`) and ``notes``; None without ``optimize``.
        ``searches``: the replayed runs (their surfaces) for the report.
    """
    spec = protocol.optimize
    if spec is None:
        return None, []
    searches: list[opt.BoxSearch] = []
    notes: list[str] = []
    for data in rec.iter_sessions(db, experiment, include_pilots=include_pilots):
        mine, problems = opt.session_searches(protocol, data)
        searches.extend(mine)
        notes.extend(problems)
    fixed = protocol.compare_with
    block = {
        "law": spec.law,
        "parameters": {k: list(v) for k, v in spec.ranges.items()},
        "fixed": spec.fixed,
        "budget": spec.budget,
        "compare_with": None if fixed is None else fixed.name,
        "searches": [opt.search_row(protocol, s) for s in searches],
        "confirmation": opt.confirmation(protocol, searches),
        "notes": notes,
    }
    return block, searches


def analyze(
    db: Session,
    experiment: Experiment,
    *,
    compare_with: Experiment | None = None,
    include_pilots: bool = False,
    exclude_flagged: bool = False,
) -> Analysis:
    """Load an experiment's observations and analyse them (optionally against another experiment).

    Pilot sessions are left out (and counted) unless ``include_pilots``; with
    ``exclude_flagged``, so are the trials the stimulus-fidelity check flagged (of both
    experiments), except from an adaptive run's replay: a procedure's every level depends
    on each earlier answer, so its runs keep every trial (a note says how many are flagged).
    """
    summary = experiment_summary(db, experiment, include_pilots=include_pilots, exclude_flagged=exclude_flagged)
    protocol = Protocol.model_validate(experiment.protocol)
    compare = None
    if compare_with is not None:
        other_protocol = Protocol.model_validate(compare_with.protocol)
        compare = (
            experiment_summary(db, compare_with, include_pilots=include_pilots, exclude_flagged=exclude_flagged),
            rec.observations(db, compare_with, include_pilots=include_pilots, exclude_flagged=exclude_flagged),
            protocol,
            other_protocol,
        )
    observations = rec.observations(db, experiment, include_pilots=include_pilots, exclude_flagged=exclude_flagged)
    analysis = analyze_records(observations, experiment=summary, compare=compare)
    analysis.psychometrics = psychometrics(db, experiment, protocol, include_pilots=include_pilots)
    flagged = summary["attempts"]["flagged"]
    if exclude_flagged and flagged:
        analysis.notes.append(f"{flagged} trial(s) flagged by the stimulus-fidelity check were left out.")
        if analysis.psychometrics is not None:
            analysis.psychometrics["notes"].append(
                f"The adaptive runs are replayed with every trial, the {flagged} flagged one(s) included "
                "(each level depends on the answers before it)."
            )
    analysis.optimization, analysis.optimize_searches = optimization(
        db, experiment, protocol, include_pilots=include_pilots
    )
    return analysis


def _m_sd(values: list[float]) -> tuple[float | None, float | None]:
    if not values:
        return None, None
    mean = sum(values) / len(values)
    if len(values) < 2:
        return mean, None
    return mean, math.sqrt(sum((x - mean) ** 2 for x in values) / (len(values) - 1))


def fidelity_section(db: Session, experiment: Experiment, protocol: Protocol, *, include_pilots: bool = False):
    """The report's stimulus-fidelity numbers over the analysed attempts (complete, not
    superseded) with stored samples: those the check can see.

    Returns None when there is no such attempt (an imported experiment has none); else ``conditions`` (per
    protocol condition: attempts checked, flagged and unchecked, commanded and apparent
    figures as M and SD over the checked trials, each trial's relative m1 error, an
    exponential law's commanded and apparent decay), ``latencies`` (every checked trial's latency, ms, with the
    condition key and whether it was flagged), ``flagged`` (subject, trial number,
    attempt, condition key, reasons), the counts, the protocol's ``thresholds``, and the
    sessions' force calibrations (``calibrations``: each calibrated session's latest;
    ``uncalibrated_sessions`` of ``sessions``).
    """
    rows = fidelity.experiment_fidelity(db, experiment.id, include_pilots=include_pilots, analysed_only=True)
    if not rows:
        return None
    by_key: dict[str, list[fidelity.TrialFidelity]] = {}
    for row in rows:
        by_key.setdefault(row.condition_key, []).append(row)
    conditions = []
    for c in protocol.conditions():
        group = by_key.get(c.key, [])
        if not group:
            continue
        records = [r.fidelity for r in group if r.fidelity is not None]

        def values(name: str, records: list[dict[str, Any]] = records) -> list[float]:
            return [float(f[name]) for f in records if isinstance(f.get(name), int | float)]

        stats = {name: _m_sd(values(name)) for name in fidelity.FIGURES}
        late = values("late_samples")
        exponential = c.mass_law == "exponential"
        conditions.append(
            {
                "key": c.key,
                "mass_law": c.mass_law,
                "mass_name": c.mass_name,
                "m1_kg": c.m1_kg,
                "m2_kg": c.m2_kg,
                "size": c.size,
                "attempts": len(group),
                "checked": len(records),
                "flagged": sum(1 for r in group if r.flagged),
                "unchecked": len(group) - len(records),
                "identified": len(values("apparent_m1_kg")),
                "commanded_m1_kg": c.m1_kg,
                "commanded_friction_n": stats["commanded_friction_n"][0],
                "apparent_m1_kg": stats["apparent_m1_kg"],
                "apparent_friction_n": stats["apparent_friction_n"],
                "latency_ms": stats["latency_ms"],
                "tracking_rms": stats["tracking_rms"],
                "late_samples": int(sum(late)) if late else None,
                # each checked trial's apparent / commanded m1 − 1 (its own commanded value:
                # an exponential law that never triggered commanded final + amplitude)
                "m1_errors": [
                    f["apparent_m1_kg"] / f["commanded_m1_kg"] - 1.0
                    for f in records
                    if isinstance(f.get("apparent_m1_kg"), int | float) and f.get("commanded_m1_kg")
                ],
                "decay": {
                    "amplitude_kg": c.mass.amplitude,
                    "rate_per_s": c.mass.rate,
                    "apparent_amplitude_kg": stats["apparent_amplitude_kg"],
                    "apparent_rate_per_s": stats["apparent_rate_per_s"],
                }
                if exponential
                else None,
            }
        )
    latencies = [
        {"condition_key": r.condition_key, "latency_ms": float(r.fidelity["latency_ms"]), "flagged": r.flagged}
        for r in rows
        if r.fidelity is not None and isinstance(r.fidelity.get("latency_ms"), int | float)
    ]
    flagged = [
        {
            "subject": r.subject_code,
            "trial": r.slot + 1,
            "attempt": r.attempt,
            "condition_key": r.condition_key,
            "reasons": list(r.fidelity.get("reasons") or []) if r.fidelity else [],
        }
        for r in rows
        if r.flagged
    ]
    checked = sum(1 for r in rows if r.fidelity is not None)
    calibrations = fidelity.session_calibrations(rows, db, experiment.id)
    limit = protocol.fidelity.force_gain_rel
    return {
        # each session's latest force calibration: its gain and whether it is off
        "calibrations": [
            {
                "subject": c.subject_code,
                "gain": c.calibration.gain,
                "at": c.calibration.at_text,
                "reference_mass_kg": c.calibration.reference_mass_kg,
                "off": abs(c.calibration.gain - 1.0) > limit,
            }
            for c in calibrations
            if c.calibration is not None
        ],
        "sessions": len(calibrations),
        "uncalibrated_sessions": sum(1 for c in calibrations if c.calibration is None),
        "conditions": conditions,
        "latencies": latencies,
        "flagged": flagged,
        "attempts": len(rows),
        "checked": checked,
        "unchecked": len(rows) - checked,
        "thresholds": fidelity.thresholds_of(protocol).to_dict(),
    }
