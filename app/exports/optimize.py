"""An experiment's optimize searches replayed from stored trials: per subject × box the tried points and the model.

Each box size's search is replayed with `app.protocols.optimize.optimize_run` from the
stored points, answers and metrics of its analysed search trials, so the recommendation
and the surface are the procedure's own. The confirmation block's trials give, per
subject × box, the objective and the maneuverability rating of each arm, and the
cohort's paired test (`app.analysis.confirmation_test`). ``analyze --json`` lists these
rows under ``optimization``; the report draws them; the exports write each trial's
stimulus beside its answers.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from app.analysis import confirmation_test
from app.protocols import ExponentialMass, Protocol, ProtocolError
from app.protocols.optimize import OptimizeRun, OptimizeTrial, objective_value, optimize_run
from app.responses.models import answer_dict
from app.sessions.models import METRIC_COLUMNS

#: Units of the searched parameters.
PARAMETER_UNITS = {"m1": "kg", "m2": "kg", "amplitude": "kg", "rate": "1/s", "floor": "kg"}


def is_optimize(stimulus: Any) -> bool:
    """Whether a trial's stored stimulus is an optimize trial's.

    Parameters
    ----------
    stimulus : dict or None

    Returns
    -------
    bool
    """
    return isinstance(stimulus, dict) and stimulus.get("kind") == "optimize"


def rendered_condition(condition: dict[str, Any], stimulus: dict[str, Any]) -> dict[str, Any]:
    """The trial's condition with the masses its optimize stimulus rendered (a pseudo-condition has the centre's).

    Parameters
    ----------
    condition : dict
        The stored condition (``Condition.to_dict()``).
    stimulus : dict
        The optimize stimulus (``OptimizeStimulus.to_dict()``).

    Returns
    -------
    dict
        ``m1_kg`` (the final m1 of a law), ``m2_kg``, ``mass_law``, ``mass_name`` and
        ``mass`` replaced.
    """
    masses = stimulus["masses"]
    if masses.get("kind", "constant") == "constant":
        return {**condition, "mass_law": "constant", "mass_name": None, "m1_kg": masses["m1"], "m2_kg": masses["m2"]}
    law = ExponentialMass.model_validate(masses)
    return {**condition, "mass_law": "exponential", "mass_name": law.name, "m1_kg": law.final, "m2_kg": law.m2}


def trial_objective(protocol: Protocol, answers: list[dict[str, Any]], trial: Any) -> float | None:
    """The objective of one trial (None when a weighted rating or metric is missing).

    Parameters
    ----------
    protocol : Protocol
        With ``optimize``.
    answers : list of dict
        The trial's answers (``answer_dict`` shape).
    trial : Trial or row
        With the metric columns.

    Returns
    -------
    float or None
    """
    assert protocol.optimize is not None
    try:
        return objective_value(protocol.optimize, answers, _metrics(trial))
    except ProtocolError:
        return None


def _metrics(trial: Any) -> dict[str, float]:
    return {name: getattr(trial, name) for name in METRIC_COLUMNS if getattr(trial, name, None) is not None}


@dataclass
class BoxSearch:
    """One subject's search of one box size and its confirmation trials."""

    subject: str
    box: str
    run: OptimizeRun | None
    #: Per search trial: ``trial`` (1-based slot), ``proposal``, ``point``, ``objective``,
    #: ``predicted``, ``predicted_sd`` (the model's belief when it proposed the point).
    tried: list[dict[str, Any]] = field(default_factory=list)
    #: Per confirmation trial: ``trial``, ``arm``, ``point``, ``objective``, ``maneuverability``.
    confirmation: list[dict[str, Any]] = field(default_factory=list)


def session_searches(protocol: Protocol, data: Any) -> tuple[list[BoxSearch], list[str]]:
    """Each box size's search of one session (``app.exports.records.SessionData``), in protocol order.

    Parameters
    ----------
    protocol : Protocol
        With ``optimize``.
    data : SessionData
        The session's analysed trials and their answers.

    Returns
    -------
    (searches, notes)
        ``searches``: one :class:`BoxSearch` per box size with analysed optimize trials;
        ``notes``: searches whose trials the procedure cannot replay, left without a model.
    """
    code = data.subject.code
    by_box: dict[str, BoxSearch] = {}
    inputs: dict[str, list[OptimizeTrial]] = {}
    for trial in data.trials:  # slot order
        stimulus = getattr(trial, "stimulus", None)
        if not is_optimize(stimulus):
            continue
        box = str(stimulus["box"])
        search = by_box.setdefault(box, BoxSearch(code, box, None))
        answers = [answer_dict(r) for r in data.responses.get(trial.id, ())]
        objective = trial_objective(protocol, answers, trial)
        point = {k: float(v) for k, v in (stimulus.get("point") or {}).items()}
        if stimulus["phase"] == "search":
            search.tried.append(
                {
                    "trial": trial.slot + 1,
                    "proposal": stimulus.get("proposal"),
                    "point": point,
                    "objective": objective,
                    "predicted": stimulus.get("predicted"),
                    "predicted_sd": stimulus.get("predicted_sd"),
                }
            )
            inputs.setdefault(box, []).append(OptimizeTrial(point=point, answers=answers, metrics=_metrics(trial)))
        else:
            rating = next((a["value"] for a in answers if a["kind"] == "maneuverability"), None)
            search.confirmation.append(
                {
                    "trial": trial.slot + 1,
                    "arm": stimulus.get("arm"),
                    "point": point,
                    "objective": objective,
                    "maneuverability": rating,
                }
            )
    faulted: dict[str, list[dict[str, float]]] = {}  # box -> the settings the rig faulted at, as the session saw them
    for stimulus in data.faulted:
        if is_optimize(stimulus) and stimulus.get("phase") == "search" and stimulus.get("point"):
            faulted.setdefault(str(stimulus["box"]), []).append({k: float(v) for k, v in stimulus["point"].items()})
    notes: list[str] = []
    out = []
    for b in protocol.box_sizes:
        search = by_box.get(b.name)
        if search is None:
            continue
        try:
            search.run = optimize_run(
                protocol,
                b.name,
                session_seed=data.session.seed,
                trials=inputs.get(b.name, []),
                faulted=faulted.get(b.name, []),
            )
        except ProtocolError as exc:
            notes.append(f"{code}, {b.name}: the search cannot be replayed ({exc}); no model.")
        out.append(search)
    return out, notes


def search_row(protocol: Protocol, search: BoxSearch) -> dict[str, Any]:
    """One subject × box as ``analyze --json`` lists it.

    Parameters
    ----------
    protocol : Protocol
        With ``optimize``.
    search : BoxSearch

    Returns
    -------
    dict
        ``subject, box, law, n_search, n_confirmation, finished, recommended`` (``point,
        predicted, predicted_sd, interval`` per parameter, or None before two counted
        trials), ``tried`` (each search trial's ``trial, proposal, point, objective,
        predicted, predicted_sd``) and ``confirmation`` (each confirmation trial's
        ``trial, arm, point, objective, maneuverability``).
    """
    assert protocol.optimize is not None
    run = search.run
    rec = None if run is None else run.recommended
    return {
        "subject": search.subject,
        "box": search.box,
        "law": protocol.optimize.law,
        "n_search": len(search.tried),
        "n_confirmation": len(search.confirmation),
        "finished": bool(run is not None and run.finished),
        "recommended": None
        if rec is None
        else {
            "point": dict(rec.point),
            "predicted": rec.predicted,
            "predicted_sd": rec.predicted_sd,
            "interval": {k: list(v) for k, v in rec.interval.items()},
        },
        "tried": search.tried,
        "confirmation": search.confirmation,
    }


def confirmation(protocol: Protocol, searches: list[BoxSearch]) -> list[dict[str, Any]]:
    """Per box size, the confirmation test of the objective and of the maneuverability rating.

    Parameters
    ----------
    protocol : Protocol
        With ``optimize``.
    searches : list of BoxSearch
        Every subject's.

    Returns
    -------
    list of dict
        ``box``, ``compare_with`` (the fixed mass condition's name), ``objective`` and
        ``maneuverability`` (`app.analysis.ConfirmationResult.as_dict`; the latter None
        without the rating), one per box size with confirmation trials.
    """
    fixed = protocol.compare_with
    out = []
    for b in protocol.box_sizes:
        rows = [
            {"subject": s.subject, **t}
            for s in searches
            if s.box == b.name
            for t in s.confirmation
            if t["arm"] in ("recommended", "fixed")
        ]
        if not rows:
            continue
        out.append(
            {
                "box": b.name,
                "compare_with": None if fixed is None else fixed.name,
                "objective": confirmation_test(rows, "objective").as_dict(),
                "maneuverability": confirmation_test(rows, "maneuverability").as_dict()
                if protocol.instruments.maneuverability
                else None,
            }
        )
    return out
