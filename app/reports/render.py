"""The HTML report: one self-contained file (inline SVG figures, one <style>, no script, no links out).

The served page carries its own Content-Security-Policy (:data:`REPORT_CSP`): the
report's CSS and matplotlib's SVG use inline styles, which the app's policy
(``style-src 'self'``) forbids. The report has no script at all, so for this response
only styles may be inline, images only ``data:``, and nothing else may load.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import io
import math
import platform
import re
import threading
from collections import OrderedDict
from pathlib import Path
from typing import Any

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
import scipy
from jinja2 import Environment, FileSystemLoader, StrictUndefined, select_autoescape
from matplotlib.figure import Figure
from sqlalchemy.orm import Session

import app as _app_package
from app import __version__
from app.analysis import format_m_sd, format_p, format_paired, format_t, no_leading_zero
from app.errors import Invalid
from app.experiments.models import Experiment
from app.exports import repository as repo
from app.exports.optimize import BoxSearch, is_optimize, rendered_condition
from app.protocols import CRITERION_LABELS, Protocol, ordered_point
from app.reports.service import MEASURE_TITLES, MOTION_MEASURES, Analysis, analyze, fidelity_section
from app.sessions.rig import SIGNAL_NAMES, decode_signals
from app.web.formatting import FILTERS, kg, significant
from sim_backend import SimResult
from sim_backend.plotting import trial_svg

REPORT_CSP = (
    "default-src 'none'; style-src 'unsafe-inline'; img-src data:; base-uri 'none'; "
    "form-action 'none'; frame-ancestors 'none'"
)
MAX_TRAJECTORIES = 12


def _templates_dir() -> Path:
    beside = Path(_app_package.__file__).resolve().parent.parent / "templates"
    return beside if beside.is_dir() else Path.cwd() / "templates"


_env = Environment(
    loader=FileSystemLoader(str(_templates_dir())),
    autoescape=select_autoescape(["html"]),
    undefined=StrictUndefined,
    trim_blocks=True,
    lstrip_blocks=True,
)
_env.filters.update(FILTERS)

# The analysis names its factors by column; the report by what they are.
FACTOR_WORDS = {
    "m1_kg": "mass m1",
    "m2_kg": "mass m2",
    "mass_law": "mass law",
    "mass": "mass condition",
    "size": "box size",
    "subject": "subject",
}
_FACTOR_RE = re.compile(r"\b(" + "|".join(sorted(FACTOR_WORDS, key=len, reverse=True)) + r")\b")


def factor_words(text: str) -> str:
    """``"m1_kg * m2_kg * size"`` → ``"mass m1 × mass m2 × box size"``."""
    return _FACTOR_RE.sub(lambda m: FACTOR_WORDS[m.group(1)], text).replace(" * ", " × ")


def _svg(fig) -> str:
    """A matplotlib figure as an inline <svg> element (no XML prolog, no DOCTYPE)."""

    buf = io.StringIO()
    fig.savefig(buf, format="svg", metadata={"Date": None})
    plt.close(fig)
    return _inline(buf.getvalue())


def _inline(svg: str) -> str:
    return svg[svg.index("<svg") :]


def _num(x: Any, digits: int = 2) -> str:
    if x is None:
        return "–"
    return f"{x:.{digits}f}"


def _mass_text(r: dict[str, Any]) -> str:
    if r.get("mass_law") in (None, "constant"):
        return f"({kg(r['m1_kg'])}, {kg(r['m2_kg'])})"
    return str(r["mass_law"])


def _mass_key(r: dict[str, Any]) -> tuple:
    return (r.get("mass_law"), r.get("m1_kg"), r.get("m2_kg"))


def parse_trial_ids(text: str | None) -> list[int] | None:
    """``"1,2"`` → ``[1, 2]``; None or blank → None (the default choice)."""
    if text is None or not text.strip():
        return None
    out = []
    for part in text.split(","):
        part = part.strip()
        if not part.isdigit() or not 1 <= int(part) <= 2**31 - 1:
            raise Invalid("trials", "must be trial ids separated by commas, e.g. 1,2")
        out.append(int(part))
    if len(out) > MAX_TRAJECTORIES:
        raise Invalid("trials", f"must name at most {MAX_TRAJECTORIES} trials")
    return out


def _pivot(rows: list[dict[str, Any]], sizes: list[str], masses: list[tuple]) -> list[dict[str, Any]]:
    cells = {(_mass_key(r), r.get("size")): r for r in rows}
    out = []
    for mk in masses:
        label_row = next((r for (k, _), r in cells.items() if k == mk), None)
        if label_row is None:
            continue
        out.append(
            {
                "mass": _mass_text(label_row),
                "cells": [
                    (
                        format_m_sd(c["mean"], c["sd"]) if (c := cells.get((mk, s))) and c["mean"] is not None else "–",
                        c["n"] if c else 0,
                    )
                    for s in sizes
                ],
            }
        )
    return out


def _fig_perceived(perceived: list[dict[str, Any]], sizes: list[str]) -> str | None:
    rows = [r for r in perceived if r["mean_kg"] is not None]
    if not rows:
        return None

    masses = list(dict.fromkeys(_mass_text(r) for r in rows))
    fig = Figure(figsize=(7.0, 3.2), constrained_layout=True)
    ax = fig.subplots()
    width = 0.8 / max(len(sizes), 1)
    for j, size in enumerate(sizes):
        xs, ys, es = [], [], []
        for i, m in enumerate(masses):
            r = next((r for r in rows if _mass_text(r) == m and r["size"] == size), None)
            if r is not None:
                xs.append(i + (j - (len(sizes) - 1) / 2) * width)
                ys.append(r["mean_N"])
                es.append(r["sd_N"] or 0.0)
        ax.bar(xs, ys, width * 0.9, yerr=es, capsize=2, label=size)
    ax.set_xticks(range(len(masses)), masses, rotation=45, ha="right", fontsize=7)
    ax.set_ylabel("perceived weight (N)")
    ax.set_xlabel("mass set (m1, m2) kg or law")
    ax.legend(fontsize=9, title="box", title_fontsize=9)
    ax.grid(True, axis="y", alpha=0.3)
    return _svg(fig)


def _not_drawn(perceived: list[dict[str, Any]]) -> list[str]:
    """The cells Figure 8 leaves out: every perceived weight in them censored."""
    return [
        f"{_mass_text(r)} {r['size']}" for r in perceived if r["mean_kg"] is None and (r["n_below"] or r["n_above"])
    ]


def _fig_criteria(scores: list[dict[str, Any]]) -> str | None:
    if not scores:
        return None

    criteria = list(dict.fromkeys(r["criterion"] for r in scores))
    conds = list(dict.fromkeys(f"{_mass_text(r)} {r.get('size') or ''}".strip() for r in scores))
    fig = Figure(figsize=(7.0, 3.2), constrained_layout=True)
    ax = fig.subplots()
    width = 0.8 / max(len(conds), 1)
    for j, cond in enumerate(conds):
        xs, ys = [], []
        for i, c in enumerate(criteria):
            r = next(
                (r for r in scores if r["criterion"] == c and f"{_mass_text(r)} {r.get('size') or ''}".strip() == cond),
                None,
            )
            if r is not None and r["mean"] is not None:
                xs.append(i + (j - (len(conds) - 1) / 2) * width)
                ys.append(r["mean"])
        ax.bar(xs, ys, width * 0.9, label=cond)
    ax.set_xticks(range(len(criteria)), [CRITERION_LABELS.get(c, c) for c in criteria], fontsize=8)
    ax.set_ylim(-3, 3)
    ax.axhline(0, color="black", lw=0.8)
    ax.set_ylabel("mean score (−3 … +3)")
    # Below the axes, a size larger than the tick labels: one entry per condition, up to 36.
    ncol = min(len(conds), 4)
    fig.set_size_inches(7.0, 3.2 + 0.24 * math.ceil(len(conds) / ncol))
    ax.legend(fontsize=9, ncol=ncol, loc="upper center", bbox_to_anchor=(0.5, -0.12), frameon=False)
    return _svg(fig)


def _trajectories(
    db: Session, experiment: Experiment, trial_ids: list[int] | None, *, include_pilots: bool = False
) -> list[dict[str, Any]]:

    pairs = repo.sessions_with_subjects(db, experiment.id, include_pilots=include_pilots)
    code_of = {s.id: (subj.code, s.subject_index + 1) for s, subj in pairs}
    trials = repo.trials_of_sessions(db, list(code_of), analysed_only=trial_ids is None)
    if trial_ids is None:
        chosen, seen = [], set()
        for t in trials:
            if t.n_samples and t.condition["size"] not in seen:
                seen.add(t.condition["size"])
                chosen.append(t)
    else:
        by_id = {t.id: t for t in trials}
        missing = [i for i in trial_ids if i not in by_id]
        if missing:
            raise Invalid("trials", f"must be trials of this experiment (not {', '.join(map(str, missing))})")
        chosen = [by_id[i] for i in trial_ids]
    out = []
    for t in chosen:
        blob, encoding = repo.signal_blob(db, t.id)
        code, session_no = code_of[t.session_id]
        c = rendered_condition(t.condition, t.stimulus) if is_optimize(t.stimulus) else t.condition
        caption = f"Subject {code}, trial {t.slot + 1} (attempt {t.attempt}), {_mass_text(c)}, {c['size']} box"
        if blob is None or encoding is None:
            out.append({"caption": caption, "svg": None})
            continue
        out.append({"caption": caption, "svg": _trajectory_svg(blob, encoding)})
    return out


# A stored signal never changes, and its drawing is most of a report's time: a report
# drawn again (a reload, the report of a trial selection) reuses the drawings of the
# trials it showed, found by the signal's digest. 32 drawings are a few MB.
_TRAJECTORIES: OrderedDict[tuple[bytes, str], str] = OrderedDict()
_TRAJECTORIES_KEPT = 32
_trajectories_lock = threading.Lock()


def _trajectory_svg(blob: bytes, encoding: str) -> str:
    """The inline SVG of a trial's stored signals (`trial_svg`), drawn once per signal."""
    key = (hashlib.blake2b(blob, digest_size=16).digest(), encoding)
    with _trajectories_lock:
        svg = _TRAJECTORIES.get(key)
        if svg is not None:
            _TRAJECTORIES.move_to_end(key)
            return svg
    signals = decode_signals(blob, encoding)
    res = SimResult(**{name: signals[name].astype(np.float64) for name in SIGNAL_NAMES})
    svg = _inline(trial_svg(res))
    with _trajectories_lock:
        _TRAJECTORIES[key] = svg
        while len(_TRAJECTORIES) > _TRAJECTORIES_KEPT:
            _TRAJECTORIES.popitem(last=False)
    return svg


def _methods(experiment: Experiment, protocol: Protocol, db: Session, analysis: Analysis) -> dict[str, Any]:

    pilots = bool(analysis.experiment.get("pilots_included"))
    pairs = repo.sessions_with_subjects(db, experiment.id, include_pilots=pilots)
    ins = protocol.instruments
    instruments = []
    if ins.maneuverability:
        instruments.append(
            "maneuverability on a 5-point scale (+2 very easy & comfortable … −2 very uneasy & uncomfortable)"
        )
    if ins.performance is not None:
        instruments.append(
            "a 7-point rating (+3 best … −3 worst) on "
            + ", ".join(CRITERION_LABELS.get(c, c).lower() for c in ins.performance.criteria)
        )
    if ins.weight_estimation is not None:
        w = ins.weight_estimation
        refs = ", ".join(kg(r) for r in sorted(w.references_kg, reverse=True))
        if w.method == "descending_series":
            instruments.append(
                f"perceived weight against reference weights ({refs} kg) presented in descending "
                "order until the box felt the same or heavier (censored outside the range)"
            )
        else:
            instruments.append(
                f"perceived weight by the method of constant stimuli ({refs} kg, {w.repeats} "
                "presentation(s) each, forced choice; PSE of a logistic fit per subject × condition)"
            )
    order = protocol.order
    return {
        "n_subjects": len(pairs),
        "n_complete": sum(1 for s, _ in pairs if s.status == "complete"),
        "codes": ", ".join(subj.code for _, subj in pairs),
        "masses": ", ".join(
            _mass_text({"mass_law": "constant" if m.kind == "constant" else m.name, "m1_kg": m.m1_kg, "m2_kg": m.m2})
            for m in protocol.mass_conditions
        ),
        "laws": [m for m in protocol.mass_conditions if m.kind == "exponential"],
        "boxes": ", ".join(f"{b.name} {b.length_cm:g}×{b.width_cm:g}×{b.height_cm:g} cm" for b in protocol.box_sizes),
        "n_conditions": sum(1 for c in protocol.conditions() if c.optimize is None),
        "repetitions": protocol.repetitions,
        "n_trials": protocol.n_trials,
        "duration": protocol.trial_duration_s,
        "order_method": order.method.replace("_", " ") + (f" by {order.block_by}" if order.block_by else ""),
        "seed": order.seed,
        "max_run": order.max_run_same_size,
        "session_seeds": [(subj.code, s.seed, s.schedule_sha256[:12]) for s, subj in pairs],
        "instruments": instruments,
        "rig": protocol.rig.overrides(),
        "software": (
            f"AssistLab {__version__} (Python {platform.python_version()}, NumPy {np.__version__}, "
            f"SciPy {scipy.__version__}, Matplotlib {matplotlib.__version__})"
        ),
        "attempts": analysis.experiment["attempts"],
        "pilot_sessions": analysis.experiment.get("pilot_sessions", 0),
        "pilots_included": pilots,
        "flagged_excluded": bool(analysis.experiment.get("flagged_excluded")),
    }


def _anova_table(a: dict[str, Any]) -> list[dict[str, Any]]:
    out = []
    for row in a["rows"]:
        out.append(
            {
                "source": factor_words(row["source"]),
                "ss": significant(row["ss"], 3),
                "df": _df(row["df"]),
                "ms": significant(row["ms"], 3),
                "F": _num(row["F"]),
                "p": _p_cell(row["p"]),
                "np2": no_leading_zero(row["np2"], 2) if row["np2"] is not None else "–",
                "eps": _num(row.get("eps_gg"), 3),
                "p_gg": _p_cell(row.get("p_gg")),
                "df_error": _df(row.get("df_error")),
            }
        )
    return out


def _p_cell(p: float | None) -> str:
    """The p column of an APA table: ``.444``, ``< .001``."""
    if p is None:
        return "–"
    text = format_p(p)
    return text[4:] if text.startswith("p = ") else text[2:]


def _df(x: Any) -> str:
    if x is None:
        return "–"
    return f"{x:.0f}" if float(x).is_integer() else f"{x:.2f}"


def _fig_run(row: dict[str, Any]) -> str:
    """One subject × condition's adaptive run: each track's level by trial (reversals ringed),
    and the proportion judged heavier per level with the pooled fit's function."""
    fig = Figure(figsize=(7.0, 2.6), constrained_layout=True)
    tracks_ax, fit_ax = fig.subplots(1, 2, gridspec_kw={"width_ratios": [3, 2]})
    trials = row["trials"]
    for name in dict.fromkeys(t["track"] for t in trials):
        mine = [(i, t) for i, t in enumerate(trials, 1) if t["track"] == name]
        xs = [i for i, _ in mine]
        tracks_ax.plot(xs, [t["level_kg"] for _, t in mine], marker=".", lw=1, label=name)
        rev = [(i, t["level_kg"]) for i, t in mine if t["reversal"]]
        if rev:
            tracks_ax.scatter(*zip(*rev), s=36, facecolors="none", edgecolors="k", linewidths=0.8)
    if row["pse"] is not None:
        tracks_ax.axhline(row["pse"], color="0.4", ls="--", lw=0.8)
    tracks_ax.set_xlabel("trial of the condition")
    tracks_ax.set_ylabel("comparison (kg)")
    tracks_ax.legend(fontsize=7, title="track (○ reversal)", title_fontsize=7)
    tracks_ax.grid(True, alpha=0.3)
    tally: dict[float, list[int]] = {}
    for t in trials:
        if t["heavier"] is not None:
            counts = tally.setdefault(t["level_kg"], [0, 0])
            counts[0] += bool(t["heavier"])
            counts[1] += 1
    if tally:
        levels = sorted(tally)
        fit_ax.scatter(
            levels,
            [tally[x][0] / tally[x][1] for x in levels],
            s=[8 + 4 * tally[x][1] for x in levels],
            alpha=0.7,
            label="observed (size: trials)",
        )
        if row["pse"] is not None and row["jnd"]:
            x = np.linspace(min(levels), max(levels), 200)
            lapse = row["lapse"] or 0.0
            # psychometric_row's fit: logistic, guess = lapse, F(pse) = 1/2, F(pse + jnd) = 3/4
            p = lapse + (1 - 2 * lapse) / (1 + np.exp(-np.log(3.0) * (x - row["pse"]) / row["jnd"]))
            fit_ax.plot(x, p, color="k", lw=1, label="fit")
            fit_ax.axvline(row["pse"], color="0.4", ls="--", lw=0.8)
    fit_ax.set_ylim(-0.03, 1.03)
    fit_ax.set_xlabel("comparison (kg)")
    fit_ax.set_ylabel("P(comparison heavier)")
    fit_ax.legend(fontsize=7)
    fit_ax.grid(True, alpha=0.3)
    return _svg(fig)


def _psychometric_context(analysis: Analysis, mass_of: dict[str, str]) -> dict[str, Any] | None:
    psy = analysis.psychometrics
    if psy is None:
        return None

    def interval(ci: list[float | None] | None, digits: int = 4) -> str:
        if not ci:
            return "–"
        return "[" + ", ".join("open" if v is None else f"{v:.{digits}g}" for v in ci) + "]"

    rows = []
    for r in psy["rows"]:
        bias = r["order_bias"]
        rows.append(
            {
                "subject": r["subject"],
                "condition": mass_of.get(r["condition"], r["condition"]),
                "n": r["n_trials"],
                "pse": "–" if r["pse"] is None else f"{r['pse']:.4g}",
                "pse_ci": interval(r["pse_ci"]),
                "jnd": "–" if r["jnd"] is None else f"{r['jnd']:.3g}",
                "jnd_ci": interval(r["jnd_ci"], 3),
                "weber": _num(r["weber"], 3),
                "lapse": _num(r["lapse"], 3),
                "status": r["status"],
                "reversal": "–"
                if r["pse_reversals"] is None
                else f"{r['pse_reversals']:.4g} ± {r['jnd_reversals']:.3g}",
                "thresholds": ", ".join(
                    f"{k} {'–' if v is None else f'{v:.4g}'}" for k, v in r["track_thresholds"].items()
                ),
                "bias": None
                if bias is None
                else (
                    f"{bias['bias_kg']:+.3g} kg {interval(bias['bias_ci'], 3)}, P(first) = {bias['p_first']:.2f}"
                    if bias.get("bias_kg") is not None
                    else f"n/a ({bias['status']})"
                ),
                "svg": _fig_run(r),
            }
        )

    def m_sd(s: dict[str, Any], key: str, digits: int) -> str:
        mean, sd = s[f"{key}_mean"], s[f"{key}_sd"]
        if mean is None:
            return "–"
        return format_m_sd(mean, sd, digits=digits) if sd is not None else f"{mean:.{digits}f} (one fit)"

    summary = [
        {
            "condition": mass_of.get(s["condition"], s["condition"]),
            "n": s["n_subjects"],
            "n_ok": s["n_ok"],
            "pse": m_sd(s, "pse", 4),
            "jnd": m_sd(s, "jnd", 4),
            "weber": m_sd(s, "weber", 3),
        }
        for s in psy["summary"]
    ]
    return {
        "method": psy["method"].replace("_", " "),
        "comparison": psy["comparison"],
        "rows": rows,
        "summary": summary,
        "notes": psy["notes"],
    }


def _condition_text(c: dict[str, Any]) -> str:
    """A condition as the report's tables name it: ``"(0.50, 0.03), small"``, ``"novel 1.a, large"``."""
    law = "constant" if c["mass_law"] == "constant" else c["mass_name"]
    return f"{_mass_text({'mass_law': law, 'm1_kg': c['m1_kg'], 'm2_kg': c['m2_kg']})}, {c['size']}"


def _fig_fidelity(section: dict[str, Any], labels: dict[str, str]) -> str | None:
    """Apparent / commanded m1 per condition (each checked trial a point, the limit shaded)
    beside the distribution of the latency (the limit dashed)."""
    conds = [c for c in section["conditions"] if c["m1_errors"]]
    lat = [r["latency_ms"] for r in section["latencies"]]
    if not conds and not lat:
        return None
    limits = section["thresholds"]
    fig = Figure(figsize=(7.0, 3.0), constrained_layout=True)
    left, right = fig.subplots(1, 2, width_ratios=(3, 2))
    band = 100 * limits["m1_rel"]
    left.axhspan(-band, band, color="0.9", zorder=0)
    rng = np.random.default_rng(0)  # the points' spread across their column only
    for i, c in enumerate(conds):
        errors = 100 * np.asarray(c["m1_errors"])
        xs = i + rng.uniform(-0.18, 0.18, errors.size)
        inside = np.abs(errors) <= band
        left.plot(xs[inside], errors[inside], "o", ms=3, color="C0", alpha=0.7)
        left.plot(xs[~inside], errors[~inside], "x", ms=4, color="C3")
    left.axhline(0, color="black", lw=0.8)
    left.set_xticks(range(len(conds)), [labels[c["key"]] for c in conds], rotation=45, ha="right", fontsize=6)
    left.set_xlim(-0.6, max(len(conds), 1) - 0.4)
    left.set_ylabel("apparent − commanded m1 (%)", fontsize=8)
    left.tick_params(axis="y", labelsize=7)
    left.grid(True, axis="y", alpha=0.3)
    if lat:
        # bins centred on whole ms (wider past 60 of them), from 0 or below to past the limit
        lo = min(0, math.floor(min(lat) + 0.5))
        hi = max(math.ceil(1.25 * limits["latency_ms"]), math.ceil(max(lat) - 0.5))
        right.hist(lat, bins=np.linspace(lo - 0.5, hi + 0.5, min(hi - lo + 1, 60) + 1), color="C0")
    right.axvline(limits["latency_ms"], color="C3", ls="--", lw=1)
    right.set_xlabel("latency beyond the servo (ms)", fontsize=8)
    right.set_ylabel("trials", fontsize=8)
    right.tick_params(labelsize=7)
    return _svg(fig)


def _fidelity_context(section: dict[str, Any] | None) -> dict[str, Any] | None:
    """The stimulus-fidelity section's rows, latency summary, flagged list and figure."""
    if section is None:
        return None
    labels = {c["key"]: _condition_text(c) for c in section["conditions"]}

    def m_sd(pair: tuple[float | None, float | None], digits: int, scale: float = 1.0) -> str:
        mean, sd = pair
        return format_m_sd(None if mean is None else mean * scale, None if sd is None else sd * scale, digits=digits)

    rows, decays = [], []
    for c in section["conditions"]:
        rows.append(
            {
                "cond": labels[c["key"]],
                "checked": c["checked"],
                "flagged": c["flagged"],
                "identified": c["identified"],
                "m1": _num(c["commanded_m1_kg"]),
                "m1_apparent": m_sd(c["apparent_m1_kg"], 3),
                "friction": _num(c["commanded_friction_n"], 3),
                "friction_apparent": m_sd(c["apparent_friction_n"], 3),
                "latency": m_sd(c["latency_ms"], 1),
                "tracking": m_sd(c["tracking_rms"], 1, 1e3),
                "late": "–" if c["late_samples"] is None else str(c["late_samples"]),
            }
        )
        if c["decay"] is not None:
            d = c["decay"]
            decays.append(
                {
                    "cond": labels[c["key"]],
                    "amplitude": _num(d["amplitude_kg"]),
                    "amplitude_apparent": m_sd(d["apparent_amplitude_kg"], 2),
                    "rate": _num(d["rate_per_s"]),
                    "rate_apparent": m_sd(d["apparent_rate_per_s"], 2),
                }
            )
    lat = np.asarray([r["latency_ms"] for r in section["latencies"]], dtype=float)
    latency = None
    if lat.size:
        p50, p95 = np.percentile(lat, [50, 95])
        latency = {
            "n": int(lat.size),
            "median": f"{p50:.1f}",
            "p95": f"{p95:.1f}",
            "max": f"{lat.max():.1f}",
            "over": int(np.count_nonzero(lat > section["thresholds"]["latency_ms"])),
        }
    flagged = [
        {**f, "cond": labels.get(f["condition_key"], f["condition_key"]), "reasons": "; ".join(f["reasons"])}
        for f in section["flagged"]
    ]
    limits = section["thresholds"]
    return {
        "rows": rows,
        "decays": decays,
        "latency": latency,
        "flagged": flagged,
        "attempts": section["attempts"],
        "checked": section["checked"],
        "unchecked": section["unchecked"],
        "sessions": section["sessions"],
        "uncalibrated_sessions": section["uncalibrated_sessions"],
        "calibrations": [{**c, "gain": f"{c['gain']:.3f}"} for c in section["calibrations"]],
        "limits": {
            "m1": f"{100 * limits['m1_rel']:g} %",
            "friction": f"{100 * limits['friction_rel']:g} %",
            "latency": f"{limits['latency_ms']:g} ms",
            "tracking": f"{1e3 * limits['tracking_rms']:g} mm/s",
            "late": str(limits["late_samples"]),
            "force_gain": f"{100 * limits['force_gain_rel']:g} %",
        },
        "svg": _fig_fidelity(section, labels),
    }


PARAMETER_LABELS = {
    "m1": "m1 (kg)",
    "m2": "m2 (kg)",
    "amplitude": "amplitude (kg)",
    "rate": "rate (1/s)",
    "floor": "floor m1 (kg)",
}


def _point_text(point: dict[str, float]) -> str:
    return ", ".join(f"{name} = {value:.3g}" for name, value in ordered_point(point).items()) or "–"


def _fig_surface(search: BoxSearch) -> str | None:
    """One subject × box: the model's mean objective over its two most sensitive parameters,
    the points tried (numbered in order) and the recommendation with its interval."""
    run = search.run
    surface = None if run is None else run.surface
    if surface is None:
        return None
    fig = Figure(figsize=(5.6, 4.0), constrained_layout=True)
    ax = fig.subplots()
    mean = np.asarray(surface.mean)
    filled = ax.contourf(surface.xs, surface.ys, mean, levels=12, cmap="viridis")
    ax.contour(surface.xs, surface.ys, np.asarray(surface.sd), levels=4, colors="white", linewidths=0.5, alpha=0.6)
    fig.colorbar(filled, ax=ax, label="predicted objective (0–1)")
    tried = [t for t in search.tried if surface.x in t["point"] and surface.y in t["point"]]
    if tried:
        xs = [t["point"][surface.x] for t in tried]
        ys = [t["point"][surface.y] for t in tried]
        ax.plot(xs, ys, color="white", lw=0.6, alpha=0.7)
        ax.scatter(xs, ys, s=22, color="white", edgecolors="black", linewidths=0.6, zorder=3, label="tried")
        for i, (x, y) in enumerate(zip(xs, ys), 1):
            ax.annotate(str(i), (x, y), xytext=(3, 3), textcoords="offset points", fontsize=6, color="white")
    rec = run.recommended if run is not None else None
    if rec is not None:
        x, y = rec.point[surface.x], rec.point[surface.y]
        (xlo, xhi), (ylo, yhi) = rec.interval[surface.x], rec.interval[surface.y]
        ax.errorbar(
            [x],
            [y],
            xerr=[[x - xlo], [xhi - x]],
            yerr=[[y - ylo], [yhi - y]],
            fmt="*",
            ms=13,
            color="#d62728",
            mec="black",
            ecolor="#d62728",
            capsize=3,
            zorder=4,
            label="recommended (interval)",
        )
    ax.set_xlabel(PARAMETER_LABELS.get(surface.x, surface.x))
    ax.set_ylabel(PARAMETER_LABELS.get(surface.y, surface.y))
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2, frameon=False)
    return _svg(fig)


def _fig_optima(searches: list[BoxSearch], protocol: Protocol) -> str | None:
    """Across subjects: each subject × box's recommended setting over two searched
    parameters (m1 × m2 when both are searched), with its interval, beside the fixed condition."""
    spec = protocol.optimize
    assert spec is not None
    names = list(spec.ranges)
    pairs = [(s, s.run.recommended) for s in searches if s.run is not None and s.run.recommended is not None]
    if not pairs or not names:
        return None
    if "m1" in names and "m2" in names:
        px, py = "m1", "m2"
    elif len(names) >= 2:
        px, py = names[0], names[1]
    else:
        px, py = names[0], None
    fig = Figure(figsize=(5.6, 4.0), constrained_layout=True)
    ax = fig.subplots()
    boxes = [b.name for b in protocol.box_sizes]
    for j, box in enumerate(boxes):
        mine = [(s, r) for s, r in pairs if s.box == box]
        if not mine:
            continue
        xs = [r.point[px] for _, r in mine]
        ys = [r.point[py] if py else j for _, r in mine]
        xerr = [
            [x - r.interval[px][0] for x, (_, r) in zip(xs, mine)],
            [r.interval[px][1] - x for x, (_, r) in zip(xs, mine)],
        ]
        yerr = (
            [
                [y - r.interval[py][0] for y, (_, r) in zip(ys, mine)],
                [r.interval[py][1] - y for y, (_, r) in zip(ys, mine)],
            ]
            if py
            else None
        )
        ax.errorbar(xs, ys, xerr=xerr, yerr=yerr, fmt="o", ms=5, capsize=2, elinewidth=0.6, alpha=0.85, label=box)
        for (s, _), x, y in zip(mine, xs, ys):
            ax.annotate(s.subject, (x, y), xytext=(3, 3), textcoords="offset points", fontsize=6)
    fixed = protocol.compare_with
    if fixed is not None and fixed.kind == "constant" and (px, py) == ("m1", "m2"):
        ax.scatter(
            [fixed.m1],
            [fixed.m2],
            marker="X",
            s=70,
            color="black",
            zorder=4,
            label=f"fixed ({kg(fixed.m1)}, {kg(fixed.m2)})",
        )
    lo, hi = spec.ranges[px]
    ax.set_xlim(lo, hi)
    ax.set_xlabel(PARAMETER_LABELS.get(px, px))
    if py:
        lo, hi = spec.ranges[py]
        ax.set_ylim(lo, hi)
        ax.set_ylabel(PARAMETER_LABELS.get(py, py))
    else:
        ax.set_yticks(range(len(boxes)), boxes)
        ax.set_ylabel("box")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, title="box", title_fontsize=7)
    return _svg(fig)


def _optimization_context(analysis: Analysis, protocol: Protocol) -> dict[str, Any] | None:
    block = analysis.optimization
    if block is None or protocol.optimize is None:
        return None
    figures = {(s.subject, s.box): s for s in analysis.optimize_searches}
    searches = []
    for row in block["searches"]:
        rec = row["recommended"]
        conf = {
            arm: [t["objective"] for t in row["confirmation"] if t["arm"] == arm and t["objective"] is not None]
            for arm in ("recommended", "fixed")
        }
        searches.append(
            {
                "subject": row["subject"],
                "box": row["box"],
                "n_search": row["n_search"],
                "n_confirmation": row["n_confirmation"],
                "finished": row["finished"],
                "point": "–" if rec is None else _point_text(rec["point"]),
                "interval": "–"
                if rec is None
                else "; ".join(f"{k} {lo:.3g}–{hi:.3g}" for k, (lo, hi) in rec["interval"].items()),
                "predicted": "–" if rec is None else f"{rec['predicted']:.2f} ({rec['predicted_sd']:.2f})",
                "confirm": " / ".join(f"{sum(v) / len(v):.2f}" if v else "–" for v in conf.values()),
                "svg": _fig_surface(figures[(row["subject"], row["box"])]),
            }
        )
    tests = []
    for c in block["confirmation"]:
        for label, result in (("Objective (0–1)", c["objective"]), ("Maneuverability (−2 … +2)", c["maneuverability"])):
            if result is None:
                continue
            t = result["test"]
            tests.append(
                {
                    "box": c["box"],
                    "measure": label,
                    "n": t["n"],
                    "recommended": format_m_sd(t["mean_a"], t["sd_a"]),
                    "fixed": format_m_sd(t["mean_b"], t["sd_b"]),
                    "diff": "–"
                    if t["mean_diff"] is None
                    else f"{t['mean_diff']:+.2f}"
                    + (f" [{t['diff_ci'][0]:+.2f}, {t['diff_ci'][1]:+.2f}]" if t["diff_ci"] else ""),
                    "apa": format_paired(t),
                    "notes": [*result["notes"], *t["notes"]],
                }
            )
    spec = protocol.optimize
    fixed = protocol.compare_with
    return {
        "law": spec.law,
        "ranges": "; ".join(f"{PARAMETER_LABELS.get(k, k)} {lo:g}–{hi:g}" for k, (lo, hi) in spec.ranges.items()),
        "fixed_params": ", ".join(f"{k} = {v:g}" for k, v in spec.fixed.items()),
        "budget": spec.budget,
        "initial": spec.initial,
        "repetitions": spec.confirmation.repetitions,
        "compare_with": None
        if fixed is None
        else _mass_text(
            {
                "mass_law": "constant" if fixed.kind == "constant" else fixed.name,
                "m1_kg": fixed.m1_kg,
                "m2_kg": fixed.m2,
            }
        ),
        "searches": searches,
        "tests": tests,
        "fig_optima": _fig_optima(analysis.optimize_searches, protocol),
        "notes": block["notes"],
    }


def build_context(
    db: Session,
    experiment: Experiment,
    *,
    trial_ids: list[int] | None = None,
    compare_with: Experiment | None = None,
    include_pilots: bool = False,
    exclude_flagged: bool = False,
) -> dict[str, Any]:
    """Everything the report template needs."""
    protocol = Protocol.model_validate(experiment.protocol)
    analysis = analyze(
        db, experiment, compare_with=compare_with, include_pilots=include_pilots, exclude_flagged=exclude_flagged
    )
    sizes = [b.name for b in protocol.box_sizes]
    masses = [(("constant" if m.kind == "constant" else m.name), m.m1_kg, m.m2) for m in protocol.mass_conditions]
    man = analysis.maneuverability
    man_rows = []
    if man:
        for r in man["rows"]:
            man_rows.append(
                {
                    "size": r["size"],
                    "rank": r["rank"],
                    "mass": _mass_text(r),
                    "n": r["n"],
                    "msd": format_m_sd(r["mean"], r["sd"], signed=True),
                    "sign": r["sign"],
                    "optimum": r["optimum"],
                }
            )
    tables = []
    number = 3
    for m in MOTION_MEASURES:
        if m in analysis.measures:
            tables.append(
                {"number": number, "title": MEASURE_TITLES[m], "rows": _pivot(analysis.measures[m], sizes, masses)}
            )
            number += 1
    comparison = None
    if analysis.comparison is not None:
        comparison = {
            "error": analysis.comparison["error"],
            "experiment1": analysis.comparison["experiment1"],
            "experiment2": analysis.comparison["experiment2"],
            "tables": [],
        }
        for m, rows in analysis.comparison["tables"].items():
            comparison["tables"].append(
                {
                    "number": number,
                    "title": MEASURE_TITLES[m],
                    "rows": [
                        {
                            "pair": f"({kg(r['m1_kg'])}, {kg(r['m2_kg'])}) → {r['mass_law']}",
                            "size": r["size"],
                            "m1": format_m_sd(r["mean1"], r["sd1"]) if r["mean1"] is not None else "–",
                            "n1": r["n1"],
                            "m2": format_m_sd(r["mean2"], r["sd2"]) if r["mean2"] is not None else "–",
                            "n2": r["n2"],
                            "change": f"{r['change_pct']:+.1f} %" if r["change_pct"] is not None else "–",
                            "test": (
                                format_t(r["t"], r["df"], r["p"])
                                if r["t"] is not None
                                else f"n/a ({r['n_paired']} paired subject(s))"
                            ),
                        }
                        for r in rows
                    ],
                }
            )
            number += 1
    perceived = [
        {
            "mass": _mass_text(r),
            "size": r["size"],
            "n": r["n"],
            "n_below": r["n_below"],
            "n_above": r["n_above"],
            "kg": format_m_sd(r["mean_kg"], r["sd_kg"], digits=3) if r["mean_kg"] is not None else "–",
            "N": format_m_sd(r["mean_N"], r["sd_N"], digits=3) if r["mean_N"] is not None else "–",
            "pct": _num(r["pct_of_m2g"], 1),
        }
        for r in analysis.perceived_weight
    ]
    scores = [
        {
            "criterion": CRITERION_LABELS.get(r["criterion"], r["criterion"]),
            "cond": f"{_mass_text(r)}, {r.get('size')}",
            "n": r["n"],
            "msd": format_m_sd(r["mean"], r["sd"], signed=True),
        }
        for r in analysis.criterion_scores
    ]
    excess = [
        {
            "cond": f"{_mass_text(r)}, {r.get('size')}",
            "n": r["n"],
            "plf": _num(r["plf_N"], 3),
            "perceived": _num(r["perceived_N"], 3),
            "excess": format_m_sd(r["mean"], r["sd"], digits=3) if r["mean"] is not None else "–",
            "n_censored": r["n_censored"],
        }
        for r in analysis.force_excess
    ]
    return {
        "experiment": experiment,
        "protocol": protocol,
        "analysis": analysis,
        "sizes": sizes,
        "methods": _methods(experiment, protocol, db, analysis),
        "maneuverability": man_rows,
        "optimum": man["optimum"] if man else {},
        "negative": man["negative"] if man else {},
        "perceived": perceived,
        "fig_perceived": _fig_perceived(analysis.perceived_weight, sizes),
        "fig_perceived_not_drawn": _not_drawn(analysis.perceived_weight),
        "tables": tables,
        "comparison": comparison,
        "scores": scores,
        "fig_criteria": _fig_criteria(analysis.criterion_scores),
        "excess": excess,
        "anovas": [
            {
                **a,
                "name": factor_words(a["name"]),
                "apa": {factor_words(source): text for source, text in a["apa"].items()},
                "notes": [factor_words(note) for note in a["notes"]],
                "table": _anova_table(a),
            }
            for a in analysis.anovas
        ],
        "fidelity": _fidelity_context(fidelity_section(db, experiment, protocol, include_pilots=include_pilots)),
        "trajectories": _trajectories(db, experiment, trial_ids, include_pilots=include_pilots),
        "psychometrics": _psychometric_context(
            analysis,
            {
                c.key: f"{_mass_text({**c.to_dict(), 'mass_law': 'constant' if c.mass_law == 'constant' else c.mass_name})}, {c.size}"
                for c in protocol.conditions()
            },
        ),
        "optimization": _optimization_context(analysis, protocol),
        "generated_at": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "mass_text": _mass_text,
    }


def render_report(
    db: Session,
    experiment: Experiment,
    *,
    trial_ids: list[int] | None = None,
    compare_with: Experiment | None = None,
    include_pilots: bool = False,
    exclude_flagged: bool = False,
) -> str:
    """The report as one HTML document (pilot sessions counted, and analysed only if asked;
    trials flagged by the stimulus-fidelity check counted, and left out if asked)."""
    context = build_context(
        db,
        experiment,
        trial_ids=trial_ids,
        compare_with=compare_with,
        include_pilots=include_pilots,
        exclude_flagged=exclude_flagged,
    )
    html = _env.get_template("reports/report.html").render(**context)
    return re.sub(r"\n\s*\n+", "\n", html)
