"""The export formats, each a generator of bytes: nothing bigger than one session is held in memory.

``stream(database, experiment_id, fmt)`` opens its own read transaction, so an HTTP
response can keep streaming after the request's own transaction has ended.
"""

from __future__ import annotations

import csv
import datetime as dt
import io
import json
import platform
import re
import zipfile
from collections.abc import Iterator
from typing import Any, Literal

import numpy as np
from sqlalchemy.orm import Session

from app import __version__
from app.db import Database
from app.experiments.models import Experiment
from app.exports import optimize
from app.exports import records as rec
from app.exports import repository as repo
from app.protocols import CRITERION_LABELS, Protocol
from app.sessions.models import METRIC_COLUMNS
from app.sessions.rig import SIGNAL_NAMES, decode_signals

ExportFormat = Literal["long", "wide", "json", "signals", "bids"]
FORMATS: tuple[str, ...] = ("long", "wide", "json", "signals", "bids")
MEDIA_TYPES = {
    "long": "text/csv; charset=utf-8",
    "wide": "text/csv; charset=utf-8",
    "json": "application/json",
    "signals": "application/zip",
    "bids": "application/zip",
}
SUFFIXES = {"long": ".long.csv", "wide": ".wide.csv", "json": ".json", "signals": ".signals.zip", "bids": ".bids.zip"}
METRIC_DESCRIPTIONS = {
    "peak_load_force": "peak load force, max |f| over the trial",
    "peak_velocity": "peak slider velocity, max |v|",
    "peak_acceleration": "peak slider acceleration, max |a|",
    "peak_displacement": "peak slider displacement, max |x|",
    "time_peak_load_force": "time of the peak load force from the trial's start",
    "time_peak_velocity": "time of the peak velocity",
    "time_peak_acceleration": "time of the peak acceleration",
    "time_peak_displacement": "time of the peak displacement",
    "lag_plf_to_peak_displacement": "time from the peak load force to the peak displacement",
    "movement_onset": "time the box started to move",
}
FIDELITY_DESCRIPTIONS = {
    "fidelity_apparent_m1_kg": "stimulus fidelity: apparent inertia the rig rendered (least squares on the samples)",
    "fidelity_apparent_friction_n": "stimulus fidelity: apparent resistance the rig rendered",
    "fidelity_apparent_amplitude_kg": "stimulus fidelity, exponential laws: apparent amplitude of the m1 decay",
    "fidelity_apparent_rate_per_s": "stimulus fidelity, exponential laws: apparent rate of the m1 decay",
    "fidelity_commanded_m1_kg": "stimulus fidelity: the m1 the protocol commanded",
    "fidelity_commanded_friction_n": "stimulus fidelity: the resistance the protocol commanded",
    "fidelity_latency_ms": "stimulus fidelity: delay from commanded to measured velocity",
    "fidelity_tracking_rms": "stimulus fidelity: RMS of commanded minus measured velocity",
    "fidelity_late_samples": "stimulus fidelity: missed or late samples (the loop's own counts)",
    "fidelity_force_gain": "stimulus fidelity: the force sensor's gain (sensed / true) from the session's force calibration",
    "fidelity_calibration_missing": "stimulus fidelity: 1 if the session has no force calibration (the gain is unchecked)",
    "fidelity_identifiable": "stimulus fidelity: 1 if the trial's motion identified the rendered dynamics, "
    "0 if it was too little or too short a push (no apparent figures, not flagged for them)",
    "fidelity_flagged": "stimulus fidelity: 1 if a figure passed the protocol's threshold, else 0",
}
SIGNAL_UNITS = {
    "t": "s",
    "force": "N",
    "xd": "m",
    "vd": "m/s",
    "x": "m",
    "v": "m/s",
    "vc": "m/s",
    "m1": "kg",
    "a": "m/s^2",
}


def filename(experiment: Experiment, fmt: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]+", "_", experiment.name).strip("_") + SUFFIXES[fmt]


def stream(
    database: Database,
    experiment_id: int,
    fmt: str,
    *,
    include_notes: bool = False,
    include_pilots: bool = False,
    progress=None,
) -> Iterator[bytes]:
    """The export ``fmt`` of an experiment as chunks of bytes, in a read transaction of its own.

    ``include_pilots``: the pilot sessions too in `long`, `wide` and `bids` (`json` and
    `signals` always have them)."""
    writer = _WRITERS[fmt]
    with database.unit_of_work(write=False) as db:
        experiment = rec.resolve_experiment(db, experiment_id)
        yield from writer(db, experiment, include_notes=include_notes, include_pilots=include_pilots, progress=progress)


# --- long -------------------------------------------------------------------------------


# A spreadsheet runs a cell that starts with one of these as a formula (OWASP's CSV
# injection rule): an experiment named '=HYPERLINK(...)' would be a link in every row.
_FORMULA_START = frozenset("=+-@\t\r")
# Numbers as the exports write them (format_number: ints, repr of floats): a negative
# value is a number, not a formula, and must stay one for R, pandas and the spreadsheet.
_NUMBER = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?|[+-]?inf|nan")


def spreadsheet_safe(cell: Any) -> Any:
    """A CSV/TSV cell that no spreadsheet runs as a formula.

    A text cell that begins with ``=``, ``+``, ``-``, ``@``, a tab or a carriage return
    gets a leading apostrophe (``'=HYPERLINK(...)``), which spreadsheets show and do not
    evaluate. A cell that is a number (``-0.5``, ``-2``, ``1e-05``) is left alone, and so
    is every cell that is not text.
    """
    if isinstance(cell, str) and cell and cell[0] in _FORMULA_START and _NUMBER.fullmatch(cell) is None:
        return "'" + cell
    return cell


class _SafeWriter:
    """``csv.writer`` with every cell passed through `spreadsheet_safe`."""

    def __init__(self, buf: io.StringIO, delimiter: str):
        self._writer = csv.writer(buf, delimiter=delimiter, lineterminator="\n")

    def writerow(self, row) -> None:
        self._writer.writerow([spreadsheet_safe(cell) for cell in row])

    def writerows(self, rows) -> None:
        for row in rows:
            self.writerow(row)


class _CsvChunks:
    """CSV (or TSV) text collected and taken as bytes; every export's CSV goes through here."""

    def __init__(self, delimiter: str = ","):
        self.buf = io.StringIO()
        self.writer = _SafeWriter(self.buf, delimiter)

    def take(self) -> bytes:
        data = self.buf.getvalue().encode("utf-8")
        self.buf.seek(0)
        self.buf.truncate()
        return data


def write_long(
    db: Session, experiment: Experiment, *, include_pilots: bool = False, progress=None, **_: Any
) -> Iterator[bytes]:
    """`long`: one CSV row per observation (see :data:`records.LONG_COLUMNS`)."""
    out = _CsvChunks()
    out.writer.writerow(rec.LONG_COLUMNS)
    yield out.take()
    protocol = Protocol.model_validate(experiment.protocol)
    for data in rec.iter_sessions(db, experiment, include_pilots=include_pilots, progress=progress):
        out.writer.writerows(rec.long_rows(experiment.name, protocol, data))
        yield out.take()


# --- wide -------------------------------------------------------------------------------


def condition_label(condition: dict[str, Any]) -> str:
    """A condition as a column-name part: ``m1_0.5_m2_0.03_large`` or ``1.a_small``."""
    law = rec.mass_law_name(condition)
    if law == "constant":
        mass = f"m1_{rec.format_number(condition['m1_kg'])}_m2_{rec.format_number(condition['m2_kg'])}"
    else:
        mass = re.sub(r"[^A-Za-z0-9._-]+", "_", law)
    return f"{mass}_{condition['size']}"


def measure_columns(protocol: Protocol) -> list[tuple[str, str | None]]:
    """(measure, criterion) pairs an experiment's protocol yields, in export order."""
    ins = protocol.instruments
    out: list[tuple[str, str | None]] = []
    if ins.maneuverability:
        out.append(("maneuverability", None))
    if ins.performance is not None:
        out.extend(("performance", c) for c in ins.performance.criteria)
    if ins.weight_estimation is not None:
        out.append(("perceived_weight_kg", None))
    if ins.adaptive_method is not None:
        out.extend([("pse_kg", None), ("jnd_kg", None)])
    out.extend((m, None) for m in METRIC_COLUMNS)
    out.extend((m, None) for m in rec.FIDELITY_MEASURES)
    return out


def _measure_name(measure: str, criterion: str | None) -> str:
    return measure if criterion is None else f"{measure}_{criterion}"


def write_wide(
    db: Session, experiment: Experiment, *, include_pilots: bool = False, progress=None, **_: Any
) -> Iterator[bytes]:
    """`wide`: one row per subject, one column per condition × measure (mean over its trials)."""
    protocol = Protocol.model_validate(experiment.protocol)
    # An optimize pseudo-condition has no masses of its own: its trials are in the per-box columns.
    conditions = [c.to_dict() for c in protocol.conditions() if c.optimize is None]
    measures = measure_columns(protocol)
    columns = [(c["key"], m, k) for c in conditions for m, k in measures]
    search_columns = optimize_wide_columns(protocol)
    out = _CsvChunks()
    out.writer.writerow(
        [
            "subject",
            "session",
            *(f"{_measure_name(m, k)}__{condition_label(c)}" for c in conditions for m, k in measures),
            *(name for name, _ in search_columns),
        ]
    )
    yield out.take()
    key_of = {(rec.mass_law_name(c), c["m1_kg"], c["m2_kg"], c["size"]): c["key"] for c in conditions}
    for data in rec.iter_sessions(db, experiment, include_pilots=include_pilots, progress=progress):
        sums: dict[tuple, list[float]] = {}
        for o in rec.session_observations(experiment.name, protocol, data, fidelity=True):
            if o["value"] is None or o["measure"] == "weight_judgement":
                continue
            key = key_of.get((o["mass_law"], o["m1_kg"], o["m2_kg"], o["size"]))
            sums.setdefault((key, o["measure"], o["criterion"] if o["measure"] == "performance" else None), []).append(
                o["value"]
            )
        cells = []
        for col in columns:
            values = sums.get(col)
            cells.append("" if not values else rec.format_number(float(np.mean(values))))
        if search_columns:
            values_of = _search_values(protocol, data)
            cells.extend(rec.format_number(values_of.get(key)) for _, key in search_columns)
        out.writer.writerow([data.subject.code, data.session.subject_index + 1, *cells])
        yield out.take()


def optimize_wide_columns(protocol: Protocol) -> list[tuple[str, tuple[str, str]]]:
    """An optimize protocol's per-box columns of `wide`: (column name, (box, value key)).

    Per box size: the recommended point's parameters, its predicted objective and SD, the
    number of search trials, and the mean objective and maneuverability of each
    confirmation arm. Empty without ``optimize``.
    """
    spec = protocol.optimize
    if spec is None:
        return []
    keys = [
        *(f"optimize_recommended_{rec.OPTIMIZE_PARAMETER_MEASURES[p].removeprefix('optimize_')}" for p in spec.ranges),
        "optimize_predicted",
        "optimize_predicted_sd",
        "optimize_n_search",
        "optimize_objective_recommended",
        "optimize_objective_fixed",
    ]
    if protocol.instruments.maneuverability:
        keys += ["maneuverability_recommended", "maneuverability_fixed"]
    return [(f"{key}__{b.name}", (b.name, key)) for b in protocol.box_sizes for key in keys]


def _search_values(protocol: Protocol, data: rec.SessionData) -> dict[tuple[str, str], float | None]:
    """The per-box `wide` cells of one session: the replayed recommendation and the confirmation means."""
    out: dict[tuple[str, str], float | None] = {}
    searches, _ = optimize.session_searches(protocol, data)
    for s in searches:
        box = s.box
        recommended = s.run.recommended if s.run is not None else None
        if recommended is not None:
            for name, value in recommended.point.items():
                key = f"optimize_recommended_{rec.OPTIMIZE_PARAMETER_MEASURES[name].removeprefix('optimize_')}"
                out[(box, key)] = value
            out[(box, "optimize_predicted")] = recommended.predicted
            out[(box, "optimize_predicted_sd")] = recommended.predicted_sd
        out[(box, "optimize_n_search")] = len(s.tried)
        for arm in ("recommended", "fixed"):
            for measure, key in (("objective", "optimize_objective"), ("maneuverability", "maneuverability")):
                values = [t[measure] for t in s.confirmation if t["arm"] == arm and t[measure] is not None]
                out[(box, f"{key}_{arm}")] = float(np.mean(values)) if values else None
    return out


# --- json -------------------------------------------------------------------------------


def _json_default(value: Any) -> Any:
    if isinstance(value, dt.datetime):
        return value.astimezone(dt.UTC).isoformat()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _dumps(value: Any) -> str:
    return json.dumps(value, default=_json_default, ensure_ascii=False, sort_keys=True)


def write_json(
    db: Session, experiment: Experiment, *, include_notes: bool = False, progress=None, **_: Any
) -> Iterator[bytes]:
    """`json`: the whole experiment, every attempt in any state, subjects by code only."""
    head = {
        "format": "assistlab.experiment",
        "format_version": 1,
        "provenance": {
            "exported_at": dt.datetime.now(dt.UTC),
            "assistlab": __version__,
            "python": platform.python_version(),
            "include_notes": include_notes,
        },
        "experiment": {
            "id": experiment.id,
            "name": experiment.name,
            "description": experiment.description,
            "preset": experiment.preset,
            "status": experiment.status,
            "protocol_sha256": experiment.protocol_sha256,
            "rig_profile": experiment.rig_profile,
            "created_by": experiment.created_by,
            "created_at": experiment.created_at,
            "updated_at": experiment.updated_at,
        },
        "protocol": experiment.protocol,
    }
    pairs = repo.sessions_with_subjects(db, experiment.id)
    subjects = []
    for _, s in pairs:
        subject = {"code": s.code, "age": s.age, "sex": s.sex, "handedness": s.handedness, "consent_at": s.consent_at}
        if include_notes:
            subject["notes"] = s.notes
        subjects.append(subject)
    head["subjects"] = subjects
    text = _dumps(head)
    yield (text[:-1] + ', "sessions": [').encode("utf-8")
    first = True
    for data in rec.iter_sessions(db, experiment, analysed_only=False, progress=progress):
        s = data.session
        body = {
            "id": s.id,
            "subject": data.subject.code,
            "subject_index": s.subject_index,
            "seed": s.seed,
            "status": s.status,
            "operator": s.operator,
            "pilot": s.pilot,
            "allocation_row": s.allocation_row,
            "consent_waived": s.consent_waived,
            "current_slot": s.current_slot,
            "schedule": s.schedule,
            "schedule_sha256": s.schedule_sha256,
            "created_by": s.created_by,
            "created_at": s.created_at,
            "started_at": s.started_at,
            "ended_at": s.ended_at,
            "abandon_reason": s.abandon_reason,
            "trials": [_trial_json(t, data.responses.get(t.id, [])) for t in data.trials],
        }
        yield (("" if first else ", ") + _dumps(body)).encode("utf-8")
        first = False
    yield b"]}\n"


def _trial_json(t, responses) -> dict[str, Any]:
    return {
        "id": t.id,
        "trial": t.slot + 1,
        "slot": t.slot,
        "attempt": t.attempt,
        "condition_key": t.condition_key,
        "condition": t.condition,
        "repetition": t.repetition,
        "trial_seed": t.trial_seed,
        "state": t.state,
        "superseded": t.superseded,
        "fault_reason": t.fault_reason,
        "started_at": t.started_at,
        "ended_at": t.ended_at,
        "completed_at": t.completed_at,
        "metrics": {name: getattr(t, name) for name in METRIC_COLUMNS},
        "n_samples": t.n_samples,
        "signals_encoding": t.signals_encoding,
        "provenance": t.provenance,
        "stimulus": t.stimulus,
        "fidelity": t.fidelity,
        "responses": [
            {
                "id": r.id,
                "kind": r.kind,
                "criterion": r.criterion,
                "value": r.value,
                "reference_kg": r.reference_kg,
                "judgement": r.judgement,
                "idempotency_key": r.idempotency_key,
                "actor": r.actor,
                "answered_at": r.answered_at,
                "created_at": r.created_at,
                "retracted_at": r.retracted_at,
            }
            for r in responses
        ],
    }


# --- zips (signals, bids) -------------------------------------------------------------------


class _Sink:
    """A write-only, non-seekable file: zipfile then writes data descriptors and never seeks."""

    def __init__(self):
        self.parts: list[bytes] = []

    def write(self, data) -> int:
        self.parts.append(data if type(data) is bytes else bytes(data))
        return len(data)

    def flush(self) -> None:
        pass

    def drain(self) -> bytes:
        out = b"".join(self.parts)
        self.parts.clear()
        return out


# Lookup tables of digit groups for the vectorised number formatting below.
_DIGITS4 = np.frombuffer("".join(f"{i:04d}" for i in range(10_000)).encode(), dtype=np.uint8).reshape(-1, 4)
_DIGITS2 = np.frombuffer("".join(f"{i:02d}" for i in range(100)).encode(), dtype=np.uint8).reshape(-1, 2)
_CELL = 16  # "+d.dddddddde+XX" and its separator
_POW10 = 10.0 ** np.arange(-40, 61)  # 10**(8 - e) for float32 exponents e = -46 … 48, by index 48 - e


def _scientific_cells(x: np.ndarray) -> np.ndarray:
    """Finite float32 values as fixed-width ``+d.dddddddde±XX`` cells, vectorised: (n, 16) bytes.

    Nine significant digits, rounded to nearest, so every float32 reads back exactly
    (the gap between 9-digit decimals is below half a float32 ulp); the 16th byte is
    left for the separator.
    """
    x = np.asarray(x, dtype=np.float64).ravel()
    ax = np.abs(x)
    zero = ax == 0
    safe = np.where(zero, 1.0, ax)
    e = np.floor(np.log10(safe)).astype(np.int64)
    m = np.rint(safe * _POW10[48 - e])
    over, under = m >= 1e9, m < 1e8  # log10 rounding at a power of ten
    if over.any() or under.any():
        e = e + over - under
        m = np.rint(safe * _POW10[48 - e])
    m = np.where(zero, 0.0, m).astype(np.int64)
    e = np.where(zero, 0, e)
    out = np.empty((x.size, _CELL), dtype=np.uint8)
    out[:, 0] = np.where(np.signbit(x), ord("-"), ord("+"))
    first = m // 100_000_000
    rest = m - first * 100_000_000
    out[:, 1] = first + ord("0")
    out[:, 2] = ord(".")
    out[:, 3:7] = _DIGITS4[rest // 10_000]
    out[:, 7:11] = _DIGITS4[rest % 10_000]
    out[:, 11] = ord("e")
    out[:, 12] = np.where(e < 0, ord("-"), ord("+"))
    out[:, 13:15] = _DIGITS2[np.abs(e)]
    out[:, 15] = ord(",")
    return out


def signals_csv(signals: dict[str, np.ndarray]) -> bytes:
    """One trial's samples as CSV, columns in the rig's order, every float32 exactly.

    Finite signals (the rule) are written in fixed-width scientific notation by
    :func:`_scientific_cells` at some 100 MB/s; a trial with NaN or infinities falls back
    to ``%.9g`` text, also exact.
    """

    table = np.column_stack([np.asarray(signals[name], dtype=np.float64) for name in SIGNAL_NAMES])
    header = (",".join(SIGNAL_NAMES) + "\n").encode("ascii")
    if not np.isfinite(table).all():
        row = ",".join(["%.9g"] * len(SIGNAL_NAMES)) + "\n"
        return header + ((row * len(table)) % tuple(table.ravel().tolist())).encode("ascii")
    cells = _scientific_cells(table).reshape(len(table), len(SIGNAL_NAMES) * _CELL)
    cells[:, -1] = ord("\n")
    return header + cells.tobytes()


def _label(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "", text) or "x"


def write_signals(db: Session, experiment: Experiment, *, progress=None, **_: Any) -> Iterator[bytes]:
    """`signals`: a zip of one CSV per stored trial attempt, plus ``index.csv``."""

    sink = _Sink()
    index = _CsvChunks()
    index.writer.writerow(
        [
            "file",
            "subject",
            "session",
            "trial",
            "attempt",
            "state",
            "superseded",
            "m1_kg",
            "m2_kg",
            "mass_law",
            "size",
            "n_samples",
        ]
    )
    # Stored, not deflated: float text compresses about 2.3× at a fifth of the speed,
    # and the stream is meant to run at disk / LAN speed.
    with zipfile.ZipFile(sink, mode="w", compression=zipfile.ZIP_STORED) as zf:
        pairs = repo.sessions_with_subjects(db, experiment.id)
        if progress is not None:
            progress.start(len(pairs))
        for session, subject in pairs:
            code, session_no = subject.code, session.subject_index + 1
            for t in repo.trials_of_sessions(db, [session.id], analysed_only=False):
                blob, encoding = repo.signal_blob(db, t.id)
                if blob is None or encoding is None:
                    continue
                name = f"sub-{code}/trial-{t.slot + 1:03d}_attempt-{t.attempt}.csv"
                zf.writestr(name, signals_csv(decode_signals(blob, encoding)))
                c = t.condition
                index.writer.writerow(
                    [
                        name,
                        code,
                        session_no,
                        t.slot + 1,
                        t.attempt,
                        t.state,
                        str(t.superseded).lower(),
                        rec.format_number(c["m1_kg"]),
                        rec.format_number(c["m2_kg"]),
                        rec.mass_law_name(c),
                        c["size"],
                        t.n_samples,
                    ]
                )
                yield sink.drain()
            db.expunge_all()
            if progress is not None:
                progress.advance()
        zf.writestr("index.csv", index.take())
        zf.writestr(
            "README.txt",
            "One CSV per trial attempt (t, force, xd, vd, x, v, vc, m1, a; units: "
            + ", ".join(f"{k} {v}" for k, v in SIGNAL_UNITS.items())
            + ").\nindex.csv lists them.\n",
        )
    if progress is not None:
        progress.finish()
    yield sink.drain()


def bids_columns(protocol: Protocol) -> dict[str, dict[str, Any]]:
    """The beh.tsv columns and their sidecar descriptions."""
    cols: dict[str, dict[str, Any]] = {
        "trial": {"Description": "trial number in the session's schedule (1-based)"},
        "attempt": {"Description": "attempt of the trial (re-runs of a faulted trial count up)"},
        "m1_kg": {"Description": "inertial mass m1 (final m1 for an exponential law)", "Units": "kg"},
        "m2_kg": {"Description": "mass of the resistive term m2", "Units": "kg"},
        "mass_law": {"Description": "'constant' for a mass set, else the name of the m1 law"},
        "size": {"Description": "box (power-assisted object) size"},
    }
    ins = protocol.instruments
    if ins.maneuverability:
        cols["maneuverability"] = {
            "Description": "maneuverability rating, 5-point scale",
            "Units": "score",
            "Levels": {
                "2": "very easy & comfortable",
                "1": "easy & comfortable",
                "0": "borderline",
                "-1": "uneasy & uncomfortable",
                "-2": "very uneasy & uncomfortable",
            },
        }
    if ins.performance is not None:
        for c in ins.performance.criteria:
            cols[f"performance_{c}"] = {
                "Description": f"rating of the system on {CRITERION_LABELS.get(c, c).lower()}, 7-point scale",
                "Units": "score",
                "Levels": {
                    "3": "best",
                    "2": "better",
                    "1": "good",
                    "0": "alike",
                    "-1": "bad",
                    "-2": "worse",
                    "-3": "worst",
                },
            }
    if ins.weight_estimation is not None:
        cols["perceived_weight_kg"] = {
            "Description": "perceived weight of the box (series estimate, direct "
            "estimate, or the condition's constant-stimuli PSE)",
            "Units": "kg",
        }
        cols["perceived_weight_note"] = {
            "Description": "censored_below / censored_above (outside the references), "
            "pse / pse_extrapolated / pse_not_converged, or n/a"
        }
    adaptive = ins.adaptive
    if adaptive is not None:
        cols["method"] = {"Description": f"adaptive procedure: {ins.adaptive_method}"}
        cols["track"] = {"Description": "the adaptive track that chose this trial's comparison"}
        cols["comparison_kg"] = {
            "Description": "the comparison level: the reference weight handed over, or the m2 of the rendered comparison",
            "Units": "kg",
        }
        if adaptive.comparison.kind == "rendered":
            cols["comparison_interval"] = {"Description": "the lift (1 or 2) that rendered the comparison"}
            cols["interval_judgement"] = {
                "Description": "the lift the subject judged heavier",
                "Levels": {"first": "the first lift", "second": "the second lift"},
            }
        else:
            cols["weight_judgement"] = {
                "Description": "the box judged against the reference weight",
                "Levels": {"heavier": "the box heavier", "same": "the same", "lighter": "the box lighter"},
            }
        cols["comparison_heavier"] = {"Description": "1 if the comparison was judged heavier, 0 if not, n/a for 'same'"}
    spec = protocol.optimize
    if spec is not None:
        cols["optimize_phase"] = {
            "Description": "the trial's part of the box size's optimization",
            "Levels": {"search": "a search trial the model proposed", "confirm": "a blinded confirmation trial"},
        }
        cols["optimize_proposal"] = {
            "Description": "index of the search trial's proposal (0-based), n/a in confirmation"
        }
        cols["optimize_arm"] = {
            "Description": "the confirmation arm, n/a in the search",
            "Levels": {"recommended": "the recommended setting", "fixed": "the fixed mass condition compared"},
        }
        for name in spec.ranges:
            measure = rec.OPTIMIZE_PARAMETER_MEASURES[name]
            cols[measure] = {
                "Description": f"the searched parameter {name} of the setting tried (n/a for the fixed arm)",
                "Units": rec.MEASURE_UNITS[measure],
            }
        cols["optimize_predicted"] = {
            "Description": "the model's predicted objective (0-1, higher better) of the setting when it was proposed"
        }
        cols["optimize_predicted_sd"] = {"Description": "the SD of that prediction"}
        cols["optimize_objective"] = {
            "Description": "the trial's objective (0-1, higher better) from its answers and metrics"
        }
    for m in METRIC_COLUMNS:
        cols[m] = {"Description": METRIC_DESCRIPTIONS[m], "Units": rec.METRIC_UNITS[m]}
    for m in rec.FIDELITY_MEASURES:
        cols[m] = {"Description": FIDELITY_DESCRIPTIONS[m], "Units": rec.FIDELITY_UNITS[m]}
        if m == "fidelity_flagged":
            del cols[m]["Units"]
            cols[m]["Levels"] = {"1": "flagged by the stimulus-fidelity check", "0": "within the thresholds"}
        if m == "fidelity_calibration_missing":
            del cols[m]["Units"]
            cols[m]["Levels"] = {"1": "no force calibration in the session", "0": "calibrated"}
        if m == "fidelity_identifiable":
            del cols[m]["Units"]
            cols[m]["Levels"] = {"1": "the rendered dynamics identified", "0": "not identifiable from the motion"}
    cols["fidelity_reasons"] = {"Description": "stimulus fidelity: why the trial was flagged (n/a when it was not)"}
    return cols


def _tsv_cell(value: Any, *, integer: bool = False) -> str:
    if value is None or value == "":
        return "n/a"
    if isinstance(value, str):
        return value
    return rec.format_number(value, integer=integer)


def write_bids(
    db: Session, experiment: Experiment, *, include_pilots: bool = False, progress=None, **_: Any
) -> Iterator[bytes]:
    """`bids`: ``sub-<code>/beh/sub-<code>_task-<experiment>_beh.tsv`` with JSON sidecars."""
    protocol = Protocol.model_validate(experiment.protocol)
    task = _label(experiment.name)
    columns = bids_columns(protocol)
    sink = _Sink()
    with zipfile.ZipFile(sink, mode="w", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr(
            "dataset_description.json",
            json.dumps(
                {
                    "Name": experiment.name,
                    "BIDSVersion": "1.9.0",
                    "DatasetType": "raw",
                    "GeneratedBy": [{"Name": "AssistLab", "Version": __version__}],
                },
                indent=2,
                ensure_ascii=False,
            ),
        )
        zf.writestr(
            f"task-{task}_beh.json",
            json.dumps(
                {
                    "TaskName": experiment.name,
                    "TaskDescription": experiment.description or protocol.description,
                },
                indent=2,
                ensure_ascii=False,
            ),
        )
        participants = _CsvChunks(delimiter="\t")
        participants.writer.writerow(["participant_id", "age", "sex", "handedness"])
        seen: set[str] = set()
        for data in rec.iter_sessions(db, experiment, include_pilots=include_pilots, progress=progress):
            label = _label(data.subject.code)
            while label in seen:
                label += "x"
            seen.add(label)
            s = data.subject
            participants.writer.writerow([f"sub-{label}", _tsv_cell(s.age), _tsv_cell(s.sex), _tsv_cell(s.handedness)])
            rows = _bids_rows(
                rec.session_observations(experiment.name, protocol, data, fidelity=True),
                columns,
                protocol.instruments.adaptive_method,
            )
            table = _CsvChunks(delimiter="\t")
            table.writer.writerow(list(columns))
            table.writer.writerows(rows)
            stem = f"sub-{label}/beh/sub-{label}_task-{task}_beh"
            zf.writestr(stem + ".tsv", table.take())
            zf.writestr(stem + ".json", json.dumps(columns, indent=2, ensure_ascii=False))
            yield sink.drain()
        zf.writestr("participants.tsv", participants.take())
        zf.writestr(
            "participants.json",
            json.dumps(
                {
                    "participant_id": {"Description": "sub-<subject code> (pseudonymous; non-alphanumerics removed)"},
                    "age": {"Description": "age", "Units": "year"},
                    "sex": {"Description": "sex as recorded"},
                    "handedness": {"Description": "handedness as recorded"},
                },
                indent=2,
            ),
        )
    yield sink.drain()


def _bids_rows(
    observations: list[dict[str, Any]], columns: dict[str, Any], method: str | None = None
) -> list[list[str]]:
    trials: dict[tuple[int, int], dict[str, Any]] = {}
    pse: dict[tuple, tuple[float | None, str | None]] = {}
    for o in observations:
        cond = (o["mass_law"], o["m1_kg"], o["m2_kg"], o["size"])
        if o["trial"] is None:
            pse[cond] = (o["value"], o["criterion"])
            continue
        row = trials.setdefault(
            (o["trial"], o["attempt"]),
            {
                "trial": o["trial"],
                "attempt": o["attempt"],
                "m1_kg": o["m1_kg"],
                "m2_kg": o["m2_kg"],
                "mass_law": o["mass_law"],
                "size": o["size"],
                "_cond": cond,
            },
        )
        m = o["measure"]
        if m == "performance":
            row[f"performance_{o['criterion']}"] = o["value"]
        elif m == "perceived_weight_kg":
            row["perceived_weight_kg"], row["perceived_weight_note"] = o["value"], o["criterion"]
        elif m == "comparison_kg":
            row["comparison_kg"], row["track"] = o["value"], o["criterion"]
            row["method"] = method
        elif m == "fidelity_flagged":
            row[m], row["fidelity_reasons"] = o["value"], o["criterion"]
        elif m == "optimize_proposal":
            row["optimize_phase"], row[m] = "search", o["value"]
        elif m == "optimize_arm":
            row["optimize_phase"], row[m] = "confirm", o["criterion"]
        elif m in ("interval_judgement", "weight_judgement"):
            if m in columns:  # adaptive trials: the one judgement; the chapter's series has several
                row[m] = o["criterion"]
        else:
            row[m] = o["value"]
    out = []
    for row in trials.values():
        if "perceived_weight_kg" in columns and row["_cond"] in pse and "perceived_weight_kg" not in row:
            row["perceived_weight_kg"], row["perceived_weight_note"] = pse[row["_cond"]]
        out.append(
            [
                _tsv_cell(
                    row.get(c),
                    integer=c
                    in (
                        "trial",
                        "attempt",
                        "comparison_interval",
                        "comparison_heavier",
                        "optimize_proposal",
                        *rec.INTEGER_FIDELITY,
                    )
                    or c == "maneuverability"
                    or c.startswith("performance_"),
                )
                for c in columns
            ]
        )
    return out


_WRITERS = {"long": write_long, "wide": write_wide, "json": write_json, "signals": write_signals, "bids": write_bids}
