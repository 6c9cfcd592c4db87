"""Import observations in the `long` format (data collected elsewhere), all or nothing.

Required columns: ``subject, m1_kg, m2_kg, size, measure, value``; optional ``mass_law``
(``constant`` when absent), ``criterion``, ``session``, ``trial``, ``attempt`` (others,
``experiment`` and ``unit`` included, are ignored). Rows are matched to the
experiment's conditions and stored in the existing tables: one session per subject
(schedule method ``import``), one trial per subject × trial number (or per subject ×
condition without a ``trial`` column) in state ``complete`` with provenance
``{"source": "import", ...}``, metrics in the trial's columns, answers as responses, an
adaptive trial's level, track and interval as its stimulus. Derived data (perceived
weights that follow from judgements, fits) are recomputed, not stored.

The file is streamed twice and stored in bounded write transactions under a holding
experiment, then published in one short transaction (`import_long`; docs/exports.md).
"""

from __future__ import annotations

import csv
import hashlib
import io
import logging
import math
import os
import re
import socket
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy.orm import Session

from app.audit import service as audit
from app.db import utcnow
from app.errors import Conflict, Invalid
from app.experiments import service as experiments
from app.experiments.repository import get
from app.experiments.schemas import ExperimentCreate, ExperimentUpdate
from app.exports import records as rec
from app.exports import repository as repo
from app.exports.models import ImportStaging
from app.protocols import (
    CHAPTER_BOXES,
    CHAPTER_REFERENCES_KG,
    AnswerRejected,
    Protocol,
    ProtocolError,
    Schedule,
    ScheduleSlot,
    derive_session_seed,
    derive_trial_seed,
    validate_answer,
)
from app.protocols.schema import CRITERION_PATTERN, NAME_PATTERN
from app.responses import service as responses
from app.sessions import repository as session_repo
from app.sessions import service as sessions
from app.sessions.models import METRIC_COLUMNS
from app.subjects import service as subjects
from app.subjects.schemas import SUBJECT_CODE_PATTERN, SubjectCreate

log = logging.getLogger(__name__)

REQUIRED_COLUMNS = ("subject", "m1_kg", "m2_kg", "size", "measure", "value")
OPTIONAL_COLUMNS = ("mass_law", "criterion", "session", "trial", "attempt")
#: Measures the importer reads: the answers and metrics, and an adaptive trial's level, track and
#: interval. ``comparison_heavier``, ``pse_kg`` and ``jnd_kg`` are derived: recomputed, not stored.
IMPORTED_MEASURES = (*rec.MEASURES, *rec.ADAPTIVE_MEASURES)
_DERIVED_MEASURES = ("comparison_heavier", "pse_kg", "jnd_kg")
# May be blank when the criterion says why (a censored perceived weight, a fit's status).
_MAY_BE_BLANK = ("perceived_weight_kg", "pse_kg", "jnd_kg")
MAX_ERRORS = 20
#: Trials and answers stored per write transaction: each batch takes the writers' turn
#: once, for about as long as a few dozen answers of a live session.
BATCH_ROWS = 2000
#: A staged import whose process has not stored a batch for this long is taken as dead
#: and discarded by the next import (one on the same host is discarded once its process is gone).
STALE_AFTER_S = 600.0
# Sessions deleted per write transaction when a staged import is discarded.
_DISCARD_SESSIONS = 20
ACTOR_SUFFIX = "import"
_EXP_NAME = re.compile(r"^exp\(final=([^,]+),amplitude=([^,]+),rate=([^,]+),threshold=([^)]+)\)\|m2=(.+)$")
# Chapter defaults for a law known only by its label (amplitude, rate, threshold).
_LAW_DEFAULTS = {"amplitude": 6.0, "rate": 6.0, "threshold": 0.01}


@dataclass(frozen=True)
class RowProblem:
    line: int
    column: str
    reason: str

    def __str__(self) -> str:
        return f"line {self.line}, column {self.column}: {self.reason}"


class ImportRejected(Invalid):
    """The file breaks a rule; nothing of it is stored. ``problems`` names each line."""

    def __init__(self, problems: list[RowProblem]):
        self.problems = problems
        first = problems[0]
        super().__init__(f"line {first.line}, column {first.column}", first.reason)
        more = f" (and {len(problems) - 1} more problem(s))" if len(problems) > 1 else ""
        self.message = "; ".join(str(p) for p in problems[:5]) + more


@dataclass
class Row:
    line: int
    subject: str
    m1_kg: float
    m2_kg: float
    mass_law: str
    size: str
    measure: str
    criterion: str | None
    value: float | None
    session: int | None
    trial: int | None
    attempt: int | None


@dataclass
class ImportResult:
    experiment_id: int
    experiment_name: str
    created_experiment: bool
    subjects_created: list[str] = field(default_factory=list)
    sessions: int = 0
    trials: int = 0
    responses: int = 0
    metrics: int = 0
    derived_skipped: int = 0


class _Problems:
    def __init__(self):
        self.items: list[RowProblem] = []

    def add(self, line: int, column: str, reason: str) -> None:
        if len(self.items) < MAX_ERRORS:
            self.items.append(RowProblem(line, column, reason))

    def raise_if_any(self) -> None:
        if self.items:
            raise ImportRejected(self.items)


def _float(text: str) -> float | None:
    try:
        x = float(text)
    except ValueError:
        return None
    return x if math.isfinite(x) else None


def _int(text: str) -> int | None:
    return int(text) if text.isdigit() and 0 < int(text) < 2**31 else None


def parse_rows(lines: Iterable[str], problems: _Problems) -> tuple[list[Row], set[str]]:
    """Parse and check each row on its own (types, names, measures)."""
    columns: set[str] = set()
    rows = list(iter_rows(lines, problems, columns))
    return rows, columns


def iter_rows(lines: Iterable[str], problems: _Problems, columns: set[str]) -> Iterator[Row]:
    """:func:`parse_rows` as a stream: each row as it is read; ``columns`` gets the header's known columns."""
    reader = csv.reader(lines)
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        problems.add(1, "-", "the file is empty")
        return
    except csv.Error as exc:
        problems.add(1, "-", f"is not valid CSV ({exc})")
        return
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    for c in missing:
        problems.add(1, c, "is a required column")
    if missing:
        return
    index = {name: header.index(name) for name in (*REQUIRED_COLUMNS, *OPTIONAL_COLUMNS) if name in header}
    columns.update(index)
    while True:
        try:
            cells = next(reader)
        except StopIteration:
            break
        except csv.Error as exc:  # e.g. a field over the csv module's size limit
            problems.add(reader.line_num or 1, "-", f"is not valid CSV ({exc})")
            break
        line = reader.line_num
        if not any(c.strip() for c in cells):
            continue
        if len(cells) != len(header):
            problems.add(line, "-", f"has {len(cells)} cells; the header has {len(header)}")
            continue

        def get(name: str, cells: list[str] = cells) -> str:
            return cells[index[name]].strip() if name in index else ""

        subject = get("subject")
        if not re.match(SUBJECT_CODE_PATTERN, subject):
            problems.add(line, "subject", "must be a subject code (letters, digits, . _ -; at most 40)")
        m1, m2 = _float(get("m1_kg")), _float(get("m2_kg"))
        for name, x in (("m1_kg", m1), ("m2_kg", m2)):
            if x is None or not 0 < x <= 100:
                problems.add(line, name, "must be a number of kg > 0 and <= 100")
        size = get("size")
        if not re.match(NAME_PATTERN, size):
            problems.add(line, "size", "must be a box name (letters, digits, . _ -)")
        law = get("mass_law") or "constant"
        measure = get("measure")
        criterion = get("criterion") or None
        if measure in rec.FIDELITY_MEASURES:
            continue  # derived from the signals, which a long file does not carry
        if measure not in IMPORTED_MEASURES:
            problems.add(line, "measure", "must be one of " + ", ".join(IMPORTED_MEASURES))
        raw = get("value")
        value = _float(raw) if raw else None
        if raw and value is None:
            problems.add(line, "value", "must be a number")
        elif value is None and not (measure in _MAY_BE_BLANK and criterion):
            problems.add(line, "value", "is required")
        if measure == "comparison_kg" and not (criterion and re.match(NAME_PATTERN, criterion)):
            problems.add(line, "criterion", "must name the comparison's track (e.g. main)")
        if measure == "interval_judgement" and criterion not in ("first", "second"):
            problems.add(line, "criterion", "must be the lift judged heavier: first or second")
        if measure == "performance" and not (criterion and re.match(CRITERION_PATTERN, criterion)):
            problems.add(line, "criterion", "must name the performance criterion (e.g. safety)")
        if measure == "weight_judgement" and criterion not in ("lighter", "same", "heavier"):
            problems.add(line, "criterion", "must be the judgement: lighter, same or heavier")
        nums = {}
        for name in ("session", "trial", "attempt"):
            text = get(name)
            nums[name] = _int(text) if text else None
            if text and nums[name] is None:
                problems.add(line, name, "must be a positive integer")
        yield Row(
            line,
            subject,
            m1 or 0.0,
            m2 or 0.0,
            law,
            size,
            measure,
            criterion,
            value,
            nums["session"],
            nums["trial"],
            nums["attempt"],
        )


def _mass_condition(law: str, m1: float, m2: float) -> dict[str, Any]:
    if law == "constant":
        return {"kind": "constant", "m1": m1, "m2": m2}
    match = _EXP_NAME.match(law)
    if match:
        final, amplitude, rate, threshold, m2_text = (float(g) for g in match.groups())
        return {
            "kind": "exponential",
            "final": final,
            "amplitude": amplitude,
            "rate": rate,
            "threshold": threshold,
            "m2": m2_text,
        }
    return {"kind": "exponential", "label": law, "final": m1, "m2": m2, **_LAW_DEFAULTS}


class _ProtocolDraft:
    """The file's distinct conditions and measures, gathered row by row (``--create``)."""

    def __init__(self):
        self.masses: dict[tuple, dict[str, Any]] = {}
        self.sizes: dict[str, None] = {}
        self.criteria: dict[str, None] = {}
        self.refs: set[float] = set()
        self.maneuverability = False
        self.weight = False

    def add(self, r: Row, problems: _Problems) -> None:
        key = (r.mass_law, r.m1_kg, r.m2_kg)
        if key not in self.masses:
            if r.mass_law != "constant" and not _EXP_NAME.match(r.mass_law) and not re.match(NAME_PATTERN, r.mass_law):
                problems.add(r.line, "mass_law", "must be 'constant' or the name of an m1 law (e.g. 1.a)")
                return
            self.masses[key] = _mass_condition(*key)
        self.sizes.setdefault(r.size, None)
        self.maneuverability |= r.measure == "maneuverability"
        if r.measure == "performance" and r.criterion:
            self.criteria.setdefault(r.criterion, None)
        if r.measure == "weight_judgement" and r.value is not None:
            self.refs.add(r.value)
        self.weight |= r.measure in ("weight_judgement", "perceived_weight_kg")

    def build(self, problems: _Problems) -> Protocol | None:
        boxes = {b["name"]: b for b in CHAPTER_BOXES}
        doc: dict[str, Any] = {
            "title": "Imported data",
            "description": "Built from the distinct conditions of an imported file; box dimensions are the "
            "chapter's for large/medium/small and unknown (10×6×5 cm placeholders) otherwise.",
            "mass_conditions": list(self.masses.values()),
            "box_sizes": [
                boxes.get(s, {"name": s, "length_cm": 10.0, "width_cm": 6.0, "height_cm": 5.0}) for s in self.sizes
            ],
            "instruments": {"maneuverability": self.maneuverability},
            "order": {"method": "fixed", "seed": 0},
        }
        if self.criteria:
            doc["instruments"]["performance"] = {"criteria": list(self.criteria)}
        if self.weight:
            doc["instruments"]["weight_estimation"] = {
                "method": "descending_series",
                "references_kg": sorted(self.refs, reverse=True) if self.refs else list(CHAPTER_REFERENCES_KG),
            }
        problems.raise_if_any()
        try:
            return Protocol.model_validate(doc)
        except Exception as exc:  # a pydantic error: name it against the file, not a protocol field
            problems.add(1, "-", f"the file's conditions do not form a valid protocol: {exc}")
            problems.raise_if_any()
        return None


def protocol_for(rows: Iterable[Row], problems: _Problems) -> Protocol | None:
    """A protocol built from the file's distinct conditions and measures (``--create``)."""
    draft = _ProtocolDraft()
    for r in rows:
        draft.add(r, problems)
    return draft.build(problems)


def _close(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)


def _match_condition(conditions: list[dict[str, Any]], r: Row) -> dict[str, Any] | None:
    for d in conditions:
        if (
            rec.mass_law_name(d) == r.mass_law
            and _close(d["m1_kg"], r.m1_kg)
            and _close(d["m2_kg"], r.m2_kg)
            and d["size"] == r.size
        ):
            return d
    return None


@dataclass
class _Trial:
    subject: str
    number: int | None
    attempt: int
    condition: dict[str, Any]
    rows: list[Row] = field(default_factory=list)


# An adaptive trial's stimulus, read into the trial rather than stored as an answer.
ADAPTIVE_ROWS = ("comparison_kg", "comparison_interval")
_FIELD_COLUMNS = {
    "value": "value",
    "value_kg": "value",
    "reference_kg": "value",
    "criterion": "criterion",
    "judgement": "criterion",
    "kind": "measure",
    "reference_label": "value",
    "heavier": "criterion",
}


def _stimulus(protocol: Protocol, t: _Trial, problems: _Problems) -> dict[str, Any] | None:
    """An adaptive trial's stimulus from its ``comparison_kg`` (track) and ``comparison_interval`` rows.

    ``index`` (the trial's number within its condition's run) is set when the session is built;
    the method of limits' ``series`` is not in the file and stays None.
    """
    level = next((r for r in t.rows if r.measure == "comparison_kg"), None)
    interval = next((r for r in t.rows if r.measure == "comparison_interval"), None)
    instrument = protocol.instruments.adaptive
    if instrument is None:
        for r in (level, interval):
            if r is not None:
                problems.add(r.line, "measure", f"{r.measure}: this experiment's protocol has no adaptive procedure")
        return None
    if level is None:
        problems.add(t.rows[0].line if t.rows else 2, "measure", "an adaptive trial needs its comparison_kg row")
        return None
    labels = instrument.comparison.labels()
    label = next((lab for kg, lab in labels.items() if _close(kg, level.value or 0.0)), None)
    if labels and label is None:
        problems.add(level.line, "value", "must be one of the protocol's comparison reference weights")
    if interval is not None and interval.value not in (1.0, 2.0):
        problems.add(interval.line, "value", "must be 1 or 2 (the lift that rendered the comparison)")
    return {
        "condition_key": t.condition["key"],
        "method": protocol.instruments.adaptive_method,
        "comparison": instrument.comparison.kind,
        "index": 0,
        "track": level.criterion,
        "level_kg": level.value,
        "interval": None if interval is None or interval.value is None else int(interval.value),
        "reference_label": label,
        "series": None,
    }


def _answers(
    protocol: Protocol, t: _Trial, problems: _Problems
) -> tuple[list[tuple[Row, dict]], dict[str, float], int, dict[str, Any] | None]:
    """The trial's answers (checked against the protocol's rules), its metrics, the derived rows
    skipped, and its adaptive stimulus (None if the protocol has no adaptive procedure)."""
    has_judgements = any(r.measure == "weight_judgement" for r in t.rows)
    weight = protocol.instruments.weight_estimation
    answers: list[tuple[Row, dict]] = []
    metrics: dict[str, float] = {}
    skipped = 0
    adaptive = protocol.instruments.adaptive_method is not None
    stimulus = _stimulus(protocol, t, problems) if adaptive or any(r.measure in ADAPTIVE_ROWS for r in t.rows) else None
    for r in t.rows:
        if r.measure in ADAPTIVE_ROWS:
            continue
        if r.measure in _DERIVED_MEASURES:
            skipped += 1
            continue
        if r.measure in METRIC_COLUMNS:
            if r.measure in metrics:
                problems.add(r.line, "measure", f"{r.measure} is given twice for this trial")
            metrics[r.measure] = r.value
            continue
        if r.measure == "perceived_weight_kg":
            if has_judgements or r.value is None:
                if r.value is None and not has_judgements:
                    problems.add(r.line, "value", "a censored perceived weight needs its weight_judgement rows")
                skipped += 1
                continue
            answer = {"kind": "weight_estimate", "value_kg": r.value}
        elif r.measure == "maneuverability":
            answer = {"kind": "maneuverability", "value": _int_value(r.value)}
        elif r.measure == "performance":
            answer = {"kind": "performance", "criterion": r.criterion, "value": _int_value(r.value)}
        elif r.measure == "interval_judgement":
            answer = {"kind": "interval_judgement", "heavier": r.criterion}
        else:
            answer = {"kind": "weight_judgement", "reference_kg": r.value, "judgement": r.criterion}
            if weight is not None and weight.method == "constant_stimuli" and not adaptive:
                # A legacy file's presentation order is its own: check each judgement alone.
                if not any(_close(r.value, x) for x in weight.references_kg):
                    problems.add(r.line, "value", "must be one of the protocol's reference weights")
                elif r.criterion not in ("heavier", "lighter"):
                    problems.add(r.line, "criterion", "must be heavier or lighter (constant stimuli)")
                answers.append((r, answer))
                continue
        if adaptive and stimulus is None:
            continue  # the missing stimulus is named already
        try:
            validate_answer(protocol, [a for _, a in answers], answer, trial_seed=0, stimulus=stimulus)
        except AnswerRejected as exc:
            problems.add(r.line, _FIELD_COLUMNS.get(exc.field, exc.field), exc.rule)
            continue
        except ProtocolError as exc:
            problems.add(r.line, "measure", str(exc))
            continue
        answers.append((r, answer))
    return answers, metrics, skipped, stimulus


def _int_value(x: float | None) -> Any:
    return int(x) if x is not None and float(x).is_integer() else x


def _find_experiment(db: Session, experiment_ref: str):
    experiment = repo.get_by_name(db, experiment_ref)
    if experiment is None and experiment_ref.isdigit():
        experiment = get(db, int(experiment_ref))
    return experiment


def _group_trials(
    protocol: Protocol, experiment_name: str, rows: list[Row], by_trial: bool, problems: _Problems
) -> tuple[dict[tuple, _Trial], int]:
    """Rows matched to the protocol's conditions and grouped into trials: by trial number where
    the file has one, else one per subject × condition. Returns the trials and the derived
    rows skipped (a subject's per-condition fits: PSE, JND)."""
    trials: dict[tuple, _Trial] = {}
    derived = 0
    conditions = [c.to_dict() for c in protocol.conditions()]
    for r in rows:
        condition = _match_condition(conditions, r)
        if condition is None:
            problems.add(
                r.line,
                "m1_kg" if r.mass_law == "constant" else "mass_law",
                f"no condition of {experiment_name!r} has mass {r.mass_law} ({r.m1_kg:g}, {r.m2_kg:g}) "
                f"and box {r.size!r}",
            )
            continue
        if by_trial and r.trial is None:
            if (r.measure == "perceived_weight_kg" and (r.criterion or "").startswith("pse")) or r.measure in (
                "pse_kg",
                "jnd_kg",
            ):
                derived += 1  # a constant-stimuli PSE: recomputed from the judgements
                continue
            problems.add(r.line, "trial", "is blank, but the file numbers its trials")
            continue
        key = (r.subject, r.trial, r.attempt or 1) if by_trial else (r.subject, condition["key"])
        t = trials.get(key)
        if t is None:
            t = trials[key] = _Trial(r.subject, r.trial, r.attempt or 1, condition)
        elif t.condition["key"] != condition["key"]:
            problems.add(r.line, "trial", f"trial {r.trial} of {r.subject} is in another condition on an earlier line")
            continue
        if (
            not by_trial
            and r.measure in ("maneuverability", *METRIC_COLUMNS)
            and any(o.measure == r.measure for o in t.rows)
        ):
            problems.add(
                r.line,
                "measure",
                f"a second {r.measure} for {r.subject} in this condition: add a trial column to tell the trials apart",
            )
            continue
        t.rows.append(r)
    return trials, derived


def _check_subjects(
    db: Session,
    experiment_id: int | None,
    experiment_name: str,
    codes: list[str],
    first_line: dict[str, int],
    create: bool,
    problems: _Problems,
) -> dict[str, int]:
    """The file's subjects that exist (code → id); each may not have a session here yet."""
    existing: dict[str, int] = {}
    for code in codes:
        subject = subjects.get_by_code(db, code)
        if subject is None:
            if not create:
                problems.add(first_line.get(code, 2), "subject", f"subject {code!r} does not exist (pass --create)")
            continue
        if experiment_id is not None and session_repo.find_session(db, experiment_id, subject.id) is not None:
            problems.add(
                first_line.get(code, 2), "subject", f"subject {code!r} already has a session in {experiment_name!r}"
            )
            continue
        existing[code] = subject.id
    problems.raise_if_any()
    return existing


def _slots(numbered: list, by_trial: bool, seed: int) -> list[ScheduleSlot]:
    """The imported session's schedule: one slot per trial number (or per trial in file order)."""
    slots, seen_rep, slot_of = [], {}, {}
    for pos, it in enumerate(numbered):
        t = it[0]
        slot = (t.number - 1) if by_trial else pos
        if slot not in slot_of:
            slot_of[slot] = True
            rep = seen_rep.get(t.condition["key"], 0)
            seen_rep[t.condition["key"]] = rep + 1
            slots.append(
                ScheduleSlot(
                    index=slot,
                    condition_key=t.condition["key"],
                    repetition=rep,
                    trial_seed=derive_trial_seed(seed, slot),
                )
            )
    return slots


@dataclass
class _Survey:
    """What the first pass over the file learns: its columns, hash, subjects and (``--create``) protocol."""

    columns: set[str]
    sha256: str
    codes: list[str]  # in session order
    first_line: dict[str, int]
    rows: int
    protocol: Protocol | None


def _survey(lines: Iterable[str], problems: _Problems, *, build_protocol: bool) -> _Survey:
    """Parse and check every row on its own, hashing the file as it streams by; nothing is kept
    per row. A subject's rows must come together (each is checked and stored as one block)."""
    digest = hashlib.sha256()
    columns: set[str] = set()
    order: dict[str, int | None] = {}
    first_line: dict[str, int] = {}
    last_line: dict[str, int] = {}
    state = {"current": None, "rows": 0}

    def hashed(lines: Iterable[str]) -> Iterator[str]:
        for line in lines:
            digest.update(line.encode("utf-8"))
            yield line

    def tracked(rows: Iterable[Row]) -> Iterator[Row]:
        for r in rows:
            state["rows"] += 1
            if r.subject != state["current"]:
                if r.subject in order:
                    problems.add(
                        r.line,
                        "subject",
                        f"the rows of subject {r.subject!r} must come together (its earlier rows end at line "
                        f"{last_line[r.subject]}); sort the file by subject",
                    )
                state["current"] = r.subject
            order.setdefault(r.subject, r.session)
            first_line.setdefault(r.subject, r.line)
            last_line[r.subject] = r.line
            yield r

    rows = tracked(iter_rows(hashed(lines), problems, columns))
    draft = _ProtocolDraft()
    for r in rows:
        if build_protocol:
            draft.add(r, problems)
    problems.raise_if_any()
    if not state["rows"]:
        raise ImportRejected([RowProblem(2, "-", "the file has no data rows")])
    protocol = draft.build(problems) if build_protocol else None
    codes = sorted(order, key=lambda c: (order[c] is None, order[c] or 0))
    return _Survey(columns, digest.hexdigest(), codes, first_line, state["rows"], protocol)


def _subject_blocks(rows: Iterable[Row]) -> Iterator[list[Row]]:
    """The rows of one subject at a time (the survey has checked that they come together)."""
    block: list[Row] = []
    for r in rows:
        if block and r.subject != block[0].subject:
            yield block
            block = []
        block.append(r)
    if block:
        yield block


_Checked = tuple[_Trial, list[tuple[Row, dict]], dict[str, float], dict[str, Any] | None]


@dataclass
class _Import:
    """One import under way: where it stages, what it has stored so far."""

    database: Any
    staging_id: int
    holding_id: int
    protocol: Protocol
    by_trial: bool
    codes: list[str]
    existing: dict[str, int]
    base_index: int
    source: str
    sha256: str
    actor: str
    result: ImportResult
    subject_ids: dict[str, int] = field(default_factory=dict)
    created_ids: list[int] = field(default_factory=list)

    def store(self, blocks: list[tuple[str, list[_Checked]]]) -> None:
        """Stage a batch of subjects' sessions in one short write transaction."""
        now = utcnow()
        provenance = {"source": "import", "file": self.source, "file_sha256": self.sha256, "imported_by": self.actor}
        index_of = {code: i for i, code in enumerate(self.codes)}
        with self.database.unit_of_work() as db:
            staged: list[sessions.ImportedSession] = []
            for code, items in blocks:
                if code not in self.subject_ids:
                    if code in self.existing:
                        self.subject_ids[code] = self.existing[code]
                    else:
                        subject = subjects.create_subject(
                            db, SubjectCreate(code=code, notes="imported"), actor=self.actor
                        )
                        self.subject_ids[code] = subject.id
                        self.created_ids.append(subject.id)
                        self.result.subjects_created.append(code)
                staged.append(self._session(code, index_of[code], items, provenance))
            stored = sessions.store_imported_sessions(db, self.holding_id, staged, actor=self.actor, now=now)
            answers = []
            for (session_id, ids), (_, items) in zip(stored, blocks, strict=True):
                numbered = self._numbered(items)
                for trial_id, (_, trial_answers, _, _) in zip(ids, numbered, strict=True):
                    for r, answer in trial_answers:
                        answers.append(
                            responses.ImportedAnswer(
                                session_id, trial_id, f"import-{self.sha256[:16]}-{r.line}", answer
                            )
                        )
            self.result.responses += responses.store_imported_answers(db, answers, actor=self.actor, now=now)
            staging = repo.get_staged_import(db, self.staging_id)
            assert staging is not None
            staging.created_subject_ids = list(self.created_ids)
            staging.heartbeat_at = now
        self.result.sessions += len(staged)
        self.result.trials += sum(len(ids) for _, ids in stored)

    def _numbered(self, items: list[_Checked]) -> list[_Checked]:
        return sorted(items, key=lambda it: (it[0].number or 0, it[0].attempt)) if self.by_trial else items

    def _session(self, code: str, position: int, items: list[_Checked], provenance: dict) -> sessions.ImportedSession:
        """One subject's imported session: its schedule (one slot per trial number) and complete trials."""
        numbered = self._numbered(items)
        seed = derive_session_seed(self.protocol.order.seed, code, self.base_index + position)
        slots = _slots(numbered, self.by_trial, seed)
        reps = {s.index: s.repetition for s in slots}
        trials = []
        runs: dict[str, int] = {}
        for pos, (t, _answers, metrics, stimulus) in enumerate(numbered):
            slot = (t.number - 1) if self.by_trial else pos
            trial_seed = derive_trial_seed(seed, slot)
            if t.attempt > 1:
                trial_seed = derive_trial_seed(trial_seed, t.attempt)
            if stimulus is not None:
                key = t.condition["key"]
                stimulus = {**stimulus, "index": runs.get(key, 0)}
                runs[key] = runs.get(key, 0) + 1
            trials.append(
                sessions.ImportedTrial(
                    slot=slot,
                    attempt=t.attempt,
                    condition_key=t.condition["key"],
                    condition=t.condition,
                    repetition=reps.get(slot, 0),
                    trial_seed=trial_seed,
                    provenance={**provenance, "line": t.rows[0].line},
                    metrics=metrics,
                    stimulus=stimulus,
                )
            )
            self.result.metrics += len(metrics)
        schedule = Schedule(method="import", seed=seed, subject_index=self.base_index + position, slots=tuple(slots))
        return sessions.ImportedSession(self.subject_ids[code], position, seed, schedule, trials)


def import_long(
    database,
    experiment_ref: str,
    open_lines: Callable[[], Iterable[str]],
    *,
    create: bool,
    actor: str,
    source: str = "file",
    progress=None,
    batch_rows: int = BATCH_ROWS,
) -> ImportResult:
    """Import a `long` file into an experiment, all of it or none, in bounded write transactions.

    ``open_lines()`` gives the file's lines; it is read twice. The first pass checks every
    row on its own (no transaction); the second checks each subject's rows against the
    protocol and stages them in batches of about ``batch_rows`` trials and answers, each
    batch its own short write transaction, under a holding experiment nobody sees. One
    short transaction then publishes the import: the staged sessions move to the
    experiment. A file that breaks a rule (`ImportRejected`), a conflict, an error or an
    interrupt discards what was staged; an import killed outright is discarded by the next one.
    """
    discard_stale_imports(database, actor=actor)
    problems = _Problems()
    with database.unit_of_work(write=False) as db:
        experiment = _find_experiment(db, experiment_ref)
    if experiment is None and not create:
        raise Invalid("EXPERIMENT", f"{experiment_ref!r} does not exist; pass --create to create it from the file")
    if experiment is not None and experiment.status == "closed":
        raise Conflict(f"experiment {experiment.name!r} is closed")
    survey = _survey(open_lines(), problems, build_protocol=experiment is None)  # no transaction open
    with database.unit_of_work(write=False) as db:
        if experiment is None:
            assert survey.protocol is not None
            protocol, name, target_id, base_index = survey.protocol, experiment_ref, None, 0
        else:
            protocol, name, target_id = Protocol.model_validate(experiment.protocol), experiment.name, experiment.id
            base_index = session_repo.count_sessions(db, experiment.id)
        existing = _check_subjects(db, target_id, name, survey.codes, survey.first_line, create, problems)
    with database.unit_of_work() as db:
        holding = experiments.create_holding_experiment(db, protocol, actor=actor)
        staging = ImportStaging(
            holding_experiment_id=holding.id,
            target=name,
            source=source[:500],
            file_sha256=survey.sha256,
            actor=actor,
            created_subject_ids=[],
            host=socket.gethostname()[:255],
            pid=os.getpid(),
        )
        db.add(staging)
        db.flush()
        staging_id, holding_id = staging.id, holding.id
    result = ImportResult(target_id or 0, name, target_id is None)
    run = _Import(
        database,
        staging_id,
        holding_id,
        protocol,
        "trial" in survey.columns,
        survey.codes,
        existing,
        base_index,
        source,
        survey.sha256,
        actor,
        result,
    )
    try:
        if progress is not None:
            progress.start(survey.rows)
        pending: list[tuple[str, list[_Checked]]] = []
        pending_rows = 0
        for block in _subject_blocks(iter_rows(open_lines(), _Problems(), set())):
            trials, derived = _group_trials(protocol, name, block, run.by_trial, problems)
            checked = []
            for t in trials.values():
                answers, metrics, skipped, stimulus = _answers(protocol, t, problems)
                derived += skipped
                checked.append((t, answers, metrics, stimulus))
            result.derived_skipped += derived
            if progress is not None:
                progress.advance(len(block))
            if problems.items:
                continue  # check the rest of the file, store nothing more
            pending.append((block[0].subject, checked))
            pending_rows += sum(1 + len(a) for _, a, _, _ in checked)
            if pending_rows >= batch_rows:
                run.store(pending)
                pending, pending_rows = [], 0
        problems.raise_if_any()
        if pending:
            run.store(pending)
        _publish(run, experiment_ref, target_id, survey.protocol)
    except BaseException:
        try:
            discard_import(database, staging_id, actor=actor)
        except Exception:  # the next import discards it (its process is gone)
            log.exception("could not discard staged import %s; the next import will", staging_id)
        raise
    if progress is not None:
        progress.finish()
    return result


def _publish(run: _Import, experiment_ref: str, target_id: int | None, new_protocol: Protocol | None) -> None:
    """One short write transaction: the staged sessions become the experiment's."""
    result = run.result
    with run.database.unit_of_work() as db:
        if target_id is None:
            assert new_protocol is not None
            experiment = experiments.create_experiment(
                db,
                ExperimentCreate(
                    name=experiment_ref, protocol=new_protocol, description=f"Imported from {run.source}."
                ),
                actor=run.actor,
            )
        else:
            experiment = get(db, target_id, for_update=True)
            if experiment is None or Protocol.model_validate(experiment.protocol) != run.protocol:
                raise Conflict(f"experiment {result.experiment_name!r} changed during the import; import again")
            if experiment.status == "closed":
                raise Conflict(f"experiment {experiment.name!r} is closed")
        sessions.publish_imported_sessions(db, run.holding_id, experiment.id, actor=run.actor)
        staging = repo.get_staged_import(db, run.staging_id)
        if staging is not None:
            db.delete(staging)
            db.flush()
        experiments.delete_holding_experiment(db, run.holding_id, actor=run.actor)
        if experiment.status == "draft":
            experiments.update_experiment(db, experiment.id, ExperimentUpdate(status="active"), actor=run.actor)
        result.experiment_id = experiment.id
        audit.record(
            db,
            actor=run.actor,
            action="experiment.import",
            entity="experiment",
            entity_id=experiment.id,
            after={
                "file": run.source,
                "file_sha256": run.sha256,
                "created": result.created_experiment,
                "subjects_created": result.subjects_created,
                "sessions": result.sessions,
                "trials": result.trials,
                "responses": result.responses,
            },
        )


def discard_import(database, staging_id: int, *, actor: str) -> bool:
    """Delete an unpublished import and everything it staged, a few sessions per write transaction."""
    with database.unit_of_work(write=False) as db:
        staging = repo.get_staged_import(db, staging_id)
        if staging is None:
            return False
        holding_id, created = staging.holding_experiment_id, list(staging.created_subject_ids or [])
    while True:
        with database.unit_of_work() as db:
            if not sessions.discard_imported_sessions(db, holding_id, limit=_DISCARD_SESSIONS, actor=actor):
                break
    with database.unit_of_work() as db:
        staging = repo.get_staged_import(db, staging_id)
        if staging is None:
            return False
        used = sessions.subjects_in_any_session(db, created)
        removed = subjects.discard_unused(db, created, used=used, actor=actor)
        db.delete(staging)
        db.flush()
        experiments.delete_holding_experiment(db, holding_id, actor=actor)
        audit.record(
            db,
            actor=actor,
            action="experiment.import_discarded",
            entity="experiment",
            entity_id=holding_id,
            after={"target": staging.target, "file": staging.source, "subjects_removed": removed},
        )
    return True


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def discard_stale_imports(database, *, actor: str, now=None) -> int:
    """Discard the imports whose process died before publishing (same host: the process is gone;
    any host: no batch stored for `STALE_AFTER_S`). Returns how many."""
    now = now or utcnow()
    host = socket.gethostname()[:255]
    with database.unit_of_work(write=False) as db:
        stale = [
            s.id
            for s in repo.staged_imports(db)
            if (s.host == host and not _process_alive(s.pid)) or (now - s.heartbeat_at).total_seconds() > STALE_AFTER_S
        ]
    for staging_id in stale:
        discard_import(database, staging_id, actor=actor)
    return len(stale)


def import_text(database, experiment_ref: str, text: str, **kwargs) -> ImportResult:
    """:func:`import_long` over a string (tests, small uploads)."""
    return import_long(database, experiment_ref, lambda: io.StringIO(text, newline=""), **kwargs)
