"""An experiment's adaptive runs replayed from stored answers: one psychometric row per subject × condition.

The rows are what ``analyze --json`` lists under ``psychometrics``, what the report
draws, and what the exports write as ``pse_kg`` and ``jnd_kg``. Each condition's run is
replayed with `app.protocols.adaptive_run` from the answers of its analysed trials, so
the levels, tracks and thresholds are the procedure's own.
"""

from __future__ import annotations

import math
from typing import Any

from app.analysis import order_bias, psychometric_row
from app.protocols import AdaptiveRun, Protocol, ProtocolError, adaptive_run
from app.responses.models import answer_dict

#: Keys of a row's ``order_bias`` (two-interval comparisons).
ORDER_BIAS_KEYS = ("status", "bias_kg", "bias_ci", "bias_jnd", "p_first", "n_comparison_first", "n_comparison_second")


def condition_runs(protocol: Protocol, data: Any) -> tuple[list[tuple[str, AdaptiveRun]], list[str]]:
    """Each condition's run of one session (``app.exports.records.SessionData``), in protocol order.

    Returns
    -------
    (runs, notes)
        ``runs``: (condition key, AdaptiveRun) for every condition with analysed trials;
        ``notes``: conditions whose answers the procedure does not accept (e.g. imported
        data), left out.
    """
    by_condition: dict[str, list[list[dict[str, Any]]]] = {}
    for trial in data.trials:  # slot order
        answers = [answer_dict(r) for r in data.responses.get(trial.id, ())]
        by_condition.setdefault(trial.condition_key, []).append(answers)
    runs, notes = [], []
    for condition in protocol.conditions():
        trials = by_condition.get(condition.key)
        if not trials:
            continue
        try:
            runs.append(
                (condition.key, adaptive_run(protocol, condition.key, session_seed=data.session.seed, trials=trials))
            )
        except ProtocolError as exc:
            notes.append(f"{data.subject.code}, {condition.key}: the answers cannot be replayed ({exc}); left out.")
    return runs, notes


def _finite(x: Any) -> float | None:
    return float(x) if x is not None and math.isfinite(float(x)) else None


def run_row(protocol: Protocol, subject: str, condition_key: str, run: AdaptiveRun) -> dict[str, Any]:
    """The psychometric row of one run: `app.analysis.psychometric_row` and what the report draws.

    Beside the keys of :data:`app.analysis.PSYCHOMETRIC_ROW_KEYS`: ``comparison``
    (reference or rendered), ``track_thresholds`` (each track's threshold as the
    procedure computed it: mean of its last reversals, QUEST+'s posterior mean PSE,
    the method of limits' crossing), ``order_bias`` (rendered comparisons:
    `app.analysis.order_bias`, else None), ``finished`` and ``trials`` (each answered
    trial's track, level, interval, answer, "comparison heavier" and whether its level is a
    reversal of its track).
    """
    ins = protocol.instruments
    instrument = ins.adaptive
    method = ins.adaptive_method
    assert instrument is not None and method is not None
    state = run.state
    tracks: dict[str, list[tuple[float, bool | None]]] = {}
    for r in run.records:
        tracks.setdefault(r.trial.track, []).append((r.trial.level, r.heavier))
    kwargs: dict[str, Any] = {}
    if method == "staircase":
        below = [t.name for t in instrument.tracks if t.target < 0.5]
        above = [t.name for t in instrument.tracks if t.target > 0.5]
        if len(below) == 1 and len(above) == 1 and below[0] in tracks and above[0] in tracks:
            kwargs["reversal_pair"] = (below[0], above[0])
        kwargs.update(
            thresholds={k: v for k, v in state.threshold.items() if k in tracks},
            final_levels={name: t.level for name, t in state.tracks.items() if name in tracks},
            scale=instrument.scale,
        )
    row = psychometric_row(subject, condition_key, method, tracks, **kwargs)
    row["comparison"] = instrument.comparison.kind
    row["finished"] = run.finished
    row["track_thresholds"] = {k: _finite(v) for k, v in state.threshold.items()}
    reversal_levels = {name: list(levels) for name, levels in state.reversals.items()}
    trials = []
    seen: dict[str, int] = {}
    for r in run.records:
        trials.append(
            {
                "track": r.trial.track,
                "level_kg": r.trial.level,
                "interval": r.trial.interval,
                "answer": r.answer,
                "heavier": r.heavier,
                "index": seen.setdefault(r.trial.track, 0),
            }
        )
        seen[r.trial.track] += 1
    _mark_reversals(trials, reversal_levels)
    row["trials"] = trials
    row["order_bias"] = None
    if instrument.comparison.kind == "rendered":
        answered = [r for r in run.records if r.answer in ("first", "second")]
        try:
            bias = order_bias(
                [r.trial.level for r in answered], [r.trial.interval for r in answered], [r.answer for r in answered]
            ).as_dict()
            row["order_bias"] = {k: bias[k] for k in ORDER_BIAS_KEYS}
        except ValueError as exc:  # fewer than 2 trials
            row["order_bias"] = {**dict.fromkeys(ORDER_BIAS_KEYS), "status": "no_data", "note": str(exc)}
    return row


def _mark_reversals(trials: list[dict[str, Any]], reversal_levels: dict[str, list[float]]) -> None:
    """Flag each trial whose level is where its track turned (the procedure's reversals, in order)."""
    by_track: dict[str, list[dict[str, Any]]] = {}
    for t in trials:
        t["reversal"] = False
        by_track.setdefault(t["track"], []).append(t)
    for name, rows in by_track.items():
        wanted = list(reversal_levels.get(name, ()))
        levels = [t["level_kg"] for t in rows]
        direction = 0
        for i in range(1, len(levels)):
            if not wanted:
                break
            if levels[i] == levels[i - 1]:
                continue
            step = 1 if levels[i] > levels[i - 1] else -1
            if direction and step != direction and math.isclose(levels[i - 1], wanted[0], rel_tol=1e-9):
                rows[i - 1]["reversal"] = True
                wanted.pop(0)
            direction = step


def cohort_summary(rows: list[dict[str, Any]], protocol: Protocol) -> list[dict[str, Any]]:
    """Per condition: subjects, fits with status ``ok``, and the mean and SD of PSE, JND and Weber over them."""
    out = []
    for condition in protocol.conditions():
        mine = [r for r in rows if r["condition"] == condition.key]
        if not mine:
            continue
        ok = [r for r in mine if r["status"] == "ok" and r["pse"] is not None]
        entry: dict[str, Any] = {"condition": condition.key, "n_subjects": len(mine), "n_ok": len(ok)}
        for key in ("pse", "jnd", "weber"):
            values = [float(r[key]) for r in ok if r[key] is not None]
            n = len(values)
            mean = math.fsum(values) / n if n else None
            sd = (
                math.sqrt(math.fsum((v - mean) ** 2 for v in values) / (n - 1)) if n >= 2 and mean is not None else None
            )
            entry[f"{key}_mean"], entry[f"{key}_sd"] = mean, sd
        out.append(entry)
    return out
