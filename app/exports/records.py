"""Stored trials and responses as observations: the rows of the `long` format and the analysis.

One observation is one measured or answered value of one trial attempt. Only the
attempts the analysis uses are turned into observations: ``state == "complete"`` and not
superseded. Pending, running, faulted and superseded attempts, and trials still awaiting
responses, are left out, and so are pilot sessions unless asked for (the `json` export
keeps them all, with their state, and the retracted answers with their ``retracted_at``).
"""

from __future__ import annotations

import functools
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy.orm import Session

from app.analysis import fit_psychometric, series_estimate
from app.errors import NotFound
from app.experiments import service as experiments
from app.experiments.models import Experiment
from app.exports import adaptive, optimize
from app.exports import repository as repo
from app.protocols import Protocol
from app.responses.models import Response, answer_dict
from app.sessions.models import METRIC_COLUMNS, ExperimentSession, Trial
from app.subjects.models import Subject

#: The columns of the `long` format, in order.
LONG_COLUMNS = (
    "experiment",
    "subject",
    "session",
    "trial",
    "attempt",
    "m1_kg",
    "m2_kg",
    "mass_law",
    "size",
    "measure",
    "criterion",
    "value",
    "unit",
)
#: Measures that are answers, in the order they are written for a trial.
RESPONSE_MEASURES = ("maneuverability", "performance", "weight_judgement", "perceived_weight_kg")
RATING_MEASURES = ("maneuverability", "performance")
#: Adaptive protocols, per trial: the comparison's level (``criterion`` = its track), the
#: lift that rendered it (1/2), the lift judged heavier (1/2, ``criterion`` first/second),
#: whether the comparison was judged heavier (1/0; none for "same"); per subject ×
#: condition (no trial number): the pooled fit's PSE and JND (``criterion`` = its status).
#: Written by the exports; the importer does not read them back (adaptive runs are not imported).
ADAPTIVE_MEASURES = (
    "comparison_kg",
    "comparison_interval",
    "interval_judgement",
    "comparison_heavier",
    "pse_kg",
    "jnd_kg",
)
#: Per trial, its stimulus-fidelity check (`app.sessions.fidelity`): the record's figures
#: as ``fidelity_<figure>``, and ``fidelity_flagged`` (1/0, ``criterion`` = the reasons).
#: Written by the exports only (the analysis leaves them out; the importer skips them).
FIDELITY_UNITS = {
    "fidelity_apparent_m1_kg": "kg",
    "fidelity_apparent_friction_n": "N",
    "fidelity_apparent_amplitude_kg": "kg",
    "fidelity_apparent_rate_per_s": "1/s",
    "fidelity_commanded_m1_kg": "kg",
    "fidelity_commanded_friction_n": "N",
    "fidelity_latency_ms": "ms",
    "fidelity_tracking_rms": "m/s",
    "fidelity_late_samples": "samples",
    "fidelity_force_gain": "1",
    "fidelity_calibration_missing": "bool",
    "fidelity_identifiable": "bool",
    "fidelity_flagged": "bool",
}
FIDELITY_MEASURES = tuple(FIDELITY_UNITS)
INTEGER_FIDELITY = (
    "fidelity_late_samples",
    "fidelity_calibration_missing",
    "fidelity_identifiable",
    "fidelity_flagged",
)

#: Optimize protocols, per trial: a search trial's proposal index (``criterion`` = the
#: phase, ``search``), a confirmation trial's arm (1 recommended, 0 fixed; ``criterion`` =
#: the arm), each searched parameter of the point tried, the model's predicted objective
#: and its SD when the point was proposed, and the trial's objective. Written by the
#: exports; the importer does not read them back (a search is not imported).
OPTIMIZE_PARAMETER_MEASURES = {
    "m1": "optimize_m1_kg",
    "m2": "optimize_m2_kg",
    "amplitude": "optimize_amplitude_kg",
    "rate": "optimize_rate_per_s",
    "floor": "optimize_floor_kg",
}
OPTIMIZE_MEASURES = (
    "optimize_proposal",
    "optimize_arm",
    *OPTIMIZE_PARAMETER_MEASURES.values(),
    "optimize_predicted",
    "optimize_predicted_sd",
    "optimize_objective",
)
INTEGER_MEASURES = (
    *RATING_MEASURES,
    "comparison_interval",
    "interval_judgement",
    "comparison_heavier",
    *INTEGER_FIDELITY,
    "optimize_proposal",
    "optimize_arm",
)
METRIC_UNITS = {
    "peak_load_force": "N",
    "peak_velocity": "m/s",
    "peak_acceleration": "m/s^2",
    "peak_displacement": "m",
    "time_peak_load_force": "s",
    "time_peak_velocity": "s",
    "time_peak_acceleration": "s",
    "time_peak_displacement": "s",
    "lag_plf_to_peak_displacement": "s",
    "movement_onset": "s",
}
MEASURE_UNITS = {
    "maneuverability": "score",
    "performance": "score",
    "weight_judgement": "kg",
    "perceived_weight_kg": "kg",
    "comparison_kg": "kg",
    "comparison_interval": "lift",
    "interval_judgement": "lift",
    "comparison_heavier": "bool",
    "pse_kg": "kg",
    "jnd_kg": "kg",
    "optimize_proposal": "index",
    "optimize_arm": "bool",
    "optimize_m1_kg": "kg",
    "optimize_m2_kg": "kg",
    "optimize_amplitude_kg": "kg",
    "optimize_rate_per_s": "1/s",
    "optimize_floor_kg": "kg",
    "optimize_predicted": "objective",
    "optimize_predicted_sd": "objective",
    "optimize_objective": "objective",
    **METRIC_UNITS,
    **FIDELITY_UNITS,
}
MEASURES = (*RESPONSE_MEASURES, *METRIC_COLUMNS)
#: ``criterion`` of a perceived weight: censored series, or how a constant-stimuli PSE came out.
CENSORED_CRITERIA = {"below": "censored_below", "above": "censored_above"}
PSE_CRITERIA = ("pse", "pse_extrapolated", "pse_not_converged")


def mass_law_name(condition: dict[str, Any]) -> str:
    """``"constant"`` for a mass set, else the law's name (its label, e.g. ``"1.a"``)."""
    return "constant" if condition.get("mass_law") == "constant" else str(condition["mass_name"])


def resolve_experiment(db: Session, ref: str | int) -> Experiment:
    """An experiment by id or by name (a number is tried as an id first)."""

    text = str(ref)
    if text.isdigit():
        try:
            return experiments.get_experiment(db, int(text))
        except NotFound:
            pass
    experiment = repo.get_by_name(db, text)
    if experiment is None:
        raise NotFound(f"experiment {text!r} not found (give its id or its exact name)")
    return experiment


@dataclass
class SessionData:
    """One session's analysed attempts and their responses."""

    session: ExperimentSession
    subject: Subject
    trials: list[Trial]
    responses: dict[int, list[Response]] = field(default_factory=dict)
    #: condition key -> condition, for trial rows read without their (identical) condition JSON
    conditions: dict[str, dict[str, Any]] = field(default_factory=dict)

    def condition_of(self, trial) -> dict[str, Any]:
        condition = getattr(trial, "condition", None)
        return condition if condition is not None else self.conditions[trial.condition_key]


def iter_sessions(
    db: Session,
    experiment: Experiment,
    *,
    analysed_only: bool = True,
    include_pilots: bool | None = None,
    exclude_flagged: bool = False,
    batch: int = 10,
    progress=None,
) -> Iterator[SessionData]:
    """Sessions in enrolment order with their trials and responses, loaded ``batch`` at a time.

    ``analysed_only`` gives the analysed attempts as plain rows (fast, read-only);
    otherwise every attempt as an ORM object, and every response, retracted ones
    included. Pilot sessions come only with ``include_pilots`` (default: not for the
    analysed attempts, yes for every attempt). ``exclude_flagged``: the analysed attempts
    without those the stimulus-fidelity check flagged (`is_flagged`). The ORM session is emptied between
    batches, so memory stays flat however many subjects there are.
    """
    pilots = (not analysed_only) if include_pilots is None else include_pilots
    pairs = repo.sessions_with_subjects(db, experiment.id, include_pilots=pilots)
    # The protocol is frozen once a session exists, so a trial's stored condition is the
    # protocol's; reading it from there spares decoding one JSON document per trial.
    conditions = {c.key: c.to_dict() for c in Protocol.model_validate(experiment.protocol).conditions()}
    if progress is not None:
        progress.start(len(pairs))
    for start in range(0, len(pairs), batch):
        chunk = pairs[start : start + batch]
        ids = [s.id for s, _ in chunk]
        if analysed_only:
            trials = repo.analysed_trial_rows(db, ids)
            if exclude_flagged:
                trials = [t for t in trials if not is_flagged(t.fidelity)]
            responses = repo.response_rows(db, [t.id for t in trials])
            for t in trials:
                if t.condition_key not in conditions:  # not the protocol's: read the stored one
                    conditions[t.condition_key] = repo.trial_condition(db, t.id)
        else:
            trials = repo.trials_of_sessions(db, ids, analysed_only=False)
            responses = repo.responses_of_trials(db, [t.id for t in trials], include_retracted=True)
        by_trial: dict[int, list[Response]] = {}
        for r in responses:
            by_trial.setdefault(r.trial_id, []).append(r)
        by_session: dict[int, list[Trial]] = {}
        for t in trials:
            by_session.setdefault(t.session_id, []).append(t)
        for session, subject in chunk:
            yield SessionData(
                session,
                subject,
                by_session.get(session.id, []),
                {t.id: by_trial.get(t.id, []) for t in by_session.get(session.id, [])},
                conditions,
            )
            if progress is not None:
                progress.advance()
        db.expunge_all()
    if progress is not None:
        progress.finish()


def is_flagged(fidelity: dict[str, Any] | None) -> bool:
    """Whether a trial's stimulus-fidelity record flags it (a trial without one is not flagged)."""
    return bool(fidelity and fidelity.get("flagged"))


def _fidelity_items(fidelity: dict[str, Any] | None) -> list[Item]:
    if not fidelity:
        return []
    items: list[Item] = []
    for measure in FIDELITY_MEASURES[:-1]:
        value = fidelity.get(measure.removeprefix("fidelity_"))
        if value is not None:
            items.append((measure, None, float(value), None))
    reasons = "; ".join(fidelity.get("reasons") or ())
    items.append(("fidelity_flagged", reasons or None, float(bool(fidelity.get("flagged"))), None))
    return items


def _base(
    experiment_name: str, subject_code: str, session_no: int, trial: Trial | None, condition: dict[str, Any]
) -> dict[str, Any]:
    return {
        "experiment": experiment_name,
        "subject": subject_code,
        "session": session_no,
        "trial": None if trial is None else trial.slot + 1,
        "attempt": None if trial is None else trial.attempt,
        "m1_kg": float(condition["m1_kg"]),
        "m2_kg": float(condition["m2_kg"]),
        "mass_law": mass_law_name(condition),
        "size": condition["size"],
    }


Item = tuple[str, str | None, float | None, str | None]  # measure, criterion, value, censored


def session_observations(
    experiment_name: str, protocol: Protocol, data: SessionData, *, fidelity: bool = False
) -> list[dict[str, Any]]:
    """Every observation of one session, trial by trial, in the `long` format's order.

    Per trial: maneuverability, performance per criterion, the weight judgements in the
    order given (``value`` = the reference in kg, ``criterion`` = the judgement of the
    box against it), the perceived weight, then each stored metric. The perceived weight
    is the direct estimate if one was given; else, for a descending series, the series
    estimate (censored ones have no value and ``criterion`` ``censored_below`` or
    ``censored_above``); for constant stimuli, the PSE of a psychometric fit over all the
    subject's trials of the condition, written after the session's trials with no
    trial number. Each observation is a dict of the `long` columns plus ``censored``.
    ``fidelity``: each trial's stimulus-fidelity figures last (:data:`FIDELITY_MEASURES`;
    the exports write them, the analysis does not use them).
    """
    units = MEASURE_UNITS
    return [
        {**base, "measure": m, "criterion": c, "value": v, "unit": units[m], "censored": z}
        for base, items in session_trials(experiment_name, protocol, data, fidelity=fidelity)
        for m, c, v, z in items
    ]


def session_trials(
    experiment_name: str, protocol: Protocol, data: SessionData, *, fidelity: bool = False
) -> list[tuple[dict[str, Any], list[Item]]]:
    """:func:`session_observations` grouped by trial: ``(trial columns, [(measure, criterion, value, censored)])``."""
    weight = protocol.instruments.weight_estimation
    refs_desc = tuple(sorted(weight.references_kg, reverse=True)) if weight is not None else ()
    series = weight is not None and weight.method == "descending_series"
    code, session_no = data.subject.code, data.session.subject_index + 1
    out: list[tuple[dict[str, Any], list[Item]]] = []
    counts: dict[str, tuple[dict[str, Any], dict[float, list[int]]]] = {}
    for trial in data.trials:
        items: list[Item] = []
        judgements: list[str] = []
        direct: float | None = None
        for r in data.responses.get(trial.id, ()):
            kind = r.kind
            if kind == "weight_judgement":
                items.append(("weight_judgement", r.judgement, r.reference_kg, None))
                judgements.append(r.judgement)
                if not series and weight is not None:
                    _, per_ref = counts.setdefault(trial.condition_key, (data.condition_of(trial), {}))
                    tally = per_ref.setdefault(float(r.reference_kg), [0, 0])
                    tally[0] += r.judgement == "heavier"
                    tally[1] += 1
            elif kind == "maneuverability":
                items.append(("maneuverability", None, r.value, None))
            elif kind == "performance":
                items.append(("performance", r.criterion, r.value, None))
            elif kind == "weight_estimate":
                direct = r.value
            elif kind == "interval_judgement":
                items.append(("interval_judgement", r.judgement, 1.0 if r.judgement == "first" else 2.0, None))
        stimulus = getattr(trial, "stimulus", None)
        condition = data.condition_of(trial)
        if optimize.is_optimize(stimulus):
            items.extend(_optimize_items(protocol, stimulus, data.responses.get(trial.id, ()), trial))
            condition = optimize.rendered_condition(condition, stimulus)
        elif stimulus is not None:
            items.extend(_adaptive_items(stimulus, data.responses.get(trial.id, ())))
        if direct is not None:
            items.append(("perceived_weight_kg", None, float(direct), None))
        elif judgements and series:
            est = _series(refs_desc, tuple(judgements))
            items.append(("perceived_weight_kg", CENSORED_CRITERIA.get(est.censored or ""), est.value_kg, est.censored))
        for name in METRIC_COLUMNS:
            value = getattr(trial, name)
            if value is not None:
                items.append((name, None, float(value), None))
        if fidelity:
            items.extend(_fidelity_items(getattr(trial, "fidelity", None)))
        out.append((_base(experiment_name, code, session_no, trial, condition), items))
    for condition, per_ref in counts.values():
        out.append((_base(experiment_name, code, session_no, None, condition), [_pse_item(per_ref)]))
    if protocol.instruments.adaptive_method is not None:
        runs, _notes = adaptive.condition_runs(protocol, data)
        conditions = {c.key: c.to_dict() for c in protocol.conditions()}
        for key, run in runs:
            row = adaptive.run_row(protocol, code, key, run)
            fit = [("pse_kg", row["status"], row["pse"], None), ("jnd_kg", row["status"], row["jnd"], None)]
            out.append((_base(experiment_name, code, session_no, None, conditions[key]), fit))
    return out


def _optimize_items(protocol: Protocol, stimulus: dict[str, Any], responses: Sequence[Any], trial: Any) -> list[Item]:
    """An optimize trial's proposal or arm, the point tried, the model's prediction and the trial's objective."""
    items: list[Item] = []
    if stimulus["phase"] == "search":
        proposal = stimulus.get("proposal")
        items.append(("optimize_proposal", "search", None if proposal is None else float(proposal), None))
    else:
        arm = stimulus.get("arm")
        items.append(("optimize_arm", arm, 1.0 if arm == "recommended" else 0.0, None))
    point = stimulus.get("point") or {}
    for name, measure in OPTIMIZE_PARAMETER_MEASURES.items():
        if name in point:
            items.append((measure, None, float(point[name]), None))
    for key in ("predicted", "predicted_sd"):
        if stimulus.get(key) is not None:
            items.append((f"optimize_{key}", None, float(stimulus[key]), None))
    objective = optimize.trial_objective(protocol, [answer_dict(r) for r in responses], trial)
    if objective is not None:
        items.append(("optimize_objective", None, objective, None))
    return items


def _adaptive_items(stimulus: dict[str, Any], responses: Sequence[Any]) -> list[Item]:
    """An adaptive trial's level, track and interval, and whether the comparison was judged heavier."""
    items: list[Item] = [("comparison_kg", str(stimulus["track"]), float(stimulus["level_kg"]), None)]
    interval = stimulus.get("interval")
    if interval is not None:
        items.append(("comparison_interval", None, float(interval), None))
    for r in responses:
        heavier = None
        if r.kind == "interval_judgement" and interval is not None:
            heavier = (r.judgement == "first") == (interval == 1)
        elif r.kind == "weight_judgement" and r.judgement in ("heavier", "lighter"):
            heavier = r.judgement == "lighter"  # the box lighter: the reference, the comparison, heavier
        if heavier is not None:
            items.append(("comparison_heavier", None, float(heavier), None))
    return items


@functools.lru_cache(maxsize=4096)
def _series(refs_desc: tuple[float, ...], judgements: tuple[str, ...]):
    # A study repeats the same few series thousands of times.
    return series_estimate(refs_desc, judgements)


def _pse_item(per_ref: dict[float, list[int]]) -> Item:
    # The subject judged the box against each reference: the reference is the comparison,
    # judged heavier whenever the box was judged lighter. PSE = perceived weight of the box.
    levels = sorted(per_ref)
    n_total = [per_ref[x][1] for x in levels]
    n_ref_heavier = [per_ref[x][1] - per_ref[x][0] for x in levels]
    try:
        fit = fit_psychometric(levels, n_ref_heavier, n_total, n_boot=0)
    except ValueError:
        return ("perceived_weight_kg", "pse_not_converged", None, None)
    if fit.pse is None or fit.status in ("not_converged", "flat"):
        return ("perceived_weight_kg", "pse_not_converged", None, None)
    return ("perceived_weight_kg", "pse_extrapolated" if fit.extrapolated else "pse", float(fit.pse), None)


def iter_observations(
    db: Session, experiment: Experiment, *, include_pilots: bool = False, exclude_flagged: bool = False, progress=None
) -> Iterator[list[dict[str, Any]]]:
    """The experiment's observations, one list per session (pilot sessions only if asked;
    ``exclude_flagged``: not the trials the stimulus-fidelity check flagged)."""
    protocol = Protocol.model_validate(experiment.protocol)
    name = experiment.name
    for data in iter_sessions(
        db, experiment, include_pilots=include_pilots, exclude_flagged=exclude_flagged, progress=progress
    ):
        yield session_observations(name, protocol, data)


def observations(
    db: Session, experiment: Experiment, *, include_pilots: bool = False, exclude_flagged: bool = False
) -> list[dict[str, Any]]:
    """All observations of an experiment (for the analysis, which needs them all at once)."""
    return [
        o
        for chunk in iter_observations(db, experiment, include_pilots=include_pilots, exclude_flagged=exclude_flagged)
        for o in chunk
    ]


def format_number(value: Any, *, integer: bool = False) -> str:
    """A CSV cell: empty for None; shortest round-tripping text for floats; ints for ratings."""
    if value is None:
        return ""
    if integer:
        return str(int(value))
    if isinstance(value, int) and not isinstance(value, bool):
        return str(value)
    return repr(float(value))


def long_rows(experiment_name: str, protocol: Protocol, data: SessionData) -> list[list[str]]:
    """One session's rows of the `long` format (the trial's cells formatted once per trial),
    each trial's stimulus-fidelity figures included."""
    rows: list[list[str]] = []
    units = MEASURE_UNITS
    for base, items in session_trials(experiment_name, protocol, data, fidelity=True):
        prefix = [
            base["experiment"],
            base["subject"],
            format_number(base["session"]),
            format_number(base["trial"]),
            format_number(base["attempt"]),
            format_number(base["m1_kg"]),
            format_number(base["m2_kg"]),
            base["mass_law"],
            base["size"],
        ]
        for m, c, v, _ in items:
            text = "" if v is None else str(int(v)) if m in INTEGER_MEASURES else repr(float(v))
            rows.append([*prefix, m, c or "", text, units[m]])
    return rows


def long_cells(obs: dict[str, Any]) -> list[str]:
    """One observation as the `long` format's cells."""
    return LongFormatter().cells(obs)


class LongFormatter:
    """`long` cells of observations; the nine cells that name the trial are formatted once per trial."""

    def __init__(self):
        self._prefix: dict[tuple, list[str]] = {}

    def cells(self, obs: dict[str, Any]) -> list[str]:
        key = (
            obs["experiment"],
            obs["subject"],
            obs["session"],
            obs["trial"],
            obs["attempt"],
            obs["m1_kg"],
            obs["m2_kg"],
            obs["mass_law"],
            obs["size"],
        )
        prefix = self._prefix.get(key)
        if prefix is None:
            if len(self._prefix) > 256:  # keys are per trial: old ones never come back
                self._prefix.clear()
            prefix = self._prefix[key] = [
                obs["experiment"],
                obs["subject"],
                format_number(obs["session"]),
                format_number(obs["trial"]),
                format_number(obs["attempt"]),
                format_number(obs["m1_kg"]),
                format_number(obs["m2_kg"]),
                obs["mass_law"],
                obs["size"],
            ]
        value = obs["value"]
        if value is None:
            text = ""
        elif obs["measure"] in INTEGER_MEASURES:
            text = str(int(value))
        else:
            text = repr(float(value))
        return [*prefix, obs["measure"], obs["criterion"] or "", text, obs["unit"]]


def chunked(items: Sequence[Any], size: int) -> Iterator[Sequence[Any]]:
    for start in range(0, len(items), size):
        yield items[start : start + size]
