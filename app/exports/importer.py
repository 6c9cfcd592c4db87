"""Import observations in the `long` format (data collected elsewhere), all or nothing.

Required columns: ``subject, m1_kg, m2_kg, size, measure, value``; optional ``mass_law``
(``constant`` when absent), ``criterion``, ``session``, ``trial``, ``attempt`` (others,
``experiment`` and ``unit`` included, are ignored). Rows are matched to the
experiment's conditions and stored in the existing tables: one session per subject
(schedule method ``import``), one trial per subject × trial number (or per subject ×
condition without a ``trial`` column) in state ``complete`` with provenance
``{"source": "import", ...}``, metrics in the trial's columns, answers as responses.
Perceived weights that follow from weight judgements in the file are derived data: they
are recomputed, not stored. Every row is checked before anything is written; the
caller's transaction stores all of it or none.
"""

from __future__ import annotations

import csv
import hashlib
import io
import math
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy.orm import Session

from app.audit import service as audit
from app.db import utcnow
from app.errors import Conflict, Invalid
from app.experiments import service as experiments
from app.experiments.repository import get
from app.experiments.schemas import ExperimentCreate
from app.exports import records as rec
from app.exports import repository as repo
from app.protocols import (
    CHAPTER_BOXES,
    CHAPTER_REFERENCES_KG,
    AnswerRejected,
    Protocol,
    Schedule,
    ScheduleSlot,
    derive_session_seed,
    derive_trial_seed,
    schedule_sha256,
    validate_answer,
)
from app.protocols.schema import CRITERION_PATTERN, NAME_PATTERN
from app.responses.models import Response
from app.responses.service import payload_sha256
from app.sessions import repository as session_repo
from app.sessions.models import METRIC_COLUMNS, ExperimentSession, Trial
from app.subjects import service as subjects
from app.subjects.schemas import SUBJECT_CODE_PATTERN, SubjectCreate

REQUIRED_COLUMNS = ("subject", "m1_kg", "m2_kg", "size", "measure", "value")
OPTIONAL_COLUMNS = ("mass_law", "criterion", "session", "trial", "attempt")
MAX_ERRORS = 20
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
    reader = csv.reader(lines)
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        problems.add(1, "-", "the file is empty")
        return [], set()
    except csv.Error as exc:
        problems.add(1, "-", f"is not valid CSV ({exc})")
        return [], set()
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    for c in missing:
        problems.add(1, c, "is a required column")
    if missing:
        return [], set()
    index = {name: header.index(name) for name in (*REQUIRED_COLUMNS, *OPTIONAL_COLUMNS) if name in header}
    rows: list[Row] = []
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
        if measure not in rec.MEASURES:
            problems.add(line, "measure", "must be one of " + ", ".join(rec.MEASURES))
        raw = get("value")
        value = _float(raw) if raw else None
        if raw and value is None:
            problems.add(line, "value", "must be a number")
        elif value is None and not (measure == "perceived_weight_kg" and criterion):
            problems.add(line, "value", "is required")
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
        rows.append(
            Row(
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
        )
    return rows, set(index)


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


def protocol_for(rows: list[Row], problems: _Problems) -> Protocol | None:
    """A protocol built from the file's distinct conditions and measures (``--create``)."""
    masses: dict[tuple, dict[str, Any]] = {}
    sizes: dict[str, None] = {}
    criteria: dict[str, None] = {}
    refs: set[float] = set()
    maneuverability = False
    weight = False
    for r in rows:
        key = (r.mass_law, r.m1_kg, r.m2_kg)
        if key not in masses:
            if r.mass_law != "constant" and not _EXP_NAME.match(r.mass_law) and not re.match(NAME_PATTERN, r.mass_law):
                problems.add(r.line, "mass_law", "must be 'constant' or the name of an m1 law (e.g. 1.a)")
                continue
            masses[key] = _mass_condition(*key)
        sizes.setdefault(r.size, None)
        maneuverability |= r.measure == "maneuverability"
        if r.measure == "performance" and r.criterion:
            criteria.setdefault(r.criterion, None)
        if r.measure == "weight_judgement" and r.value is not None:
            refs.add(r.value)
        weight |= r.measure in ("weight_judgement", "perceived_weight_kg")
    boxes = {b["name"]: b for b in CHAPTER_BOXES}
    doc: dict[str, Any] = {
        "title": "Imported data",
        "description": "Built from the distinct conditions of an imported file; box dimensions are the "
        "chapter's for large/medium/small and unknown (10×6×5 cm placeholders) otherwise.",
        "mass_conditions": list(masses.values()),
        "box_sizes": [boxes.get(s, {"name": s, "length_cm": 10.0, "width_cm": 6.0, "height_cm": 5.0}) for s in sizes],
        "instruments": {"maneuverability": maneuverability},
        "order": {"method": "fixed", "seed": 0},
    }
    if criteria:
        doc["instruments"]["performance"] = {"criteria": list(criteria)}
    if weight:
        doc["instruments"]["weight_estimation"] = {
            "method": "descending_series",
            "references_kg": sorted(refs, reverse=True) if refs else list(CHAPTER_REFERENCES_KG),
        }
    problems.raise_if_any()
    try:
        return Protocol.model_validate(doc)
    except Exception as exc:  # a pydantic error: name it against the file, not a protocol field
        problems.add(1, "-", f"the file's conditions do not form a valid protocol: {exc}")
        problems.raise_if_any()
    return None


def _close(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)


def _match_condition(protocol: Protocol, r: Row) -> dict[str, Any] | None:
    for c in protocol.conditions():
        d = c.to_dict()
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


_FIELD_COLUMNS = {
    "value": "value",
    "value_kg": "value",
    "reference_kg": "value",
    "criterion": "criterion",
    "judgement": "criterion",
    "kind": "measure",
    "reference_label": "value",
}


def _answers(
    protocol: Protocol, t: _Trial, problems: _Problems
) -> tuple[list[tuple[Row, dict]], dict[str, float], int]:
    """The trial's answers (checked against the protocol's rules), its metrics, and derived rows skipped."""
    has_judgements = any(r.measure == "weight_judgement" for r in t.rows)
    weight = protocol.instruments.weight_estimation
    answers: list[tuple[Row, dict]] = []
    metrics: dict[str, float] = {}
    skipped = 0
    for r in t.rows:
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
        else:
            answer = {"kind": "weight_judgement", "reference_kg": r.value, "judgement": r.criterion}
            if weight is not None and weight.method == "constant_stimuli":
                # A legacy file's presentation order is its own: check each judgement alone.
                if not any(_close(r.value, x) for x in weight.references_kg):
                    problems.add(r.line, "value", "must be one of the protocol's reference weights")
                elif r.criterion not in ("heavier", "lighter"):
                    problems.add(r.line, "criterion", "must be heavier or lighter (constant stimuli)")
                answers.append((r, answer))
                continue
        try:
            validate_answer(protocol, [a for _, a in answers], answer, trial_seed=0)
        except AnswerRejected as exc:
            problems.add(r.line, _FIELD_COLUMNS.get(exc.field, exc.field), exc.rule)
            continue
        answers.append((r, answer))
    return answers, metrics, skipped


def _int_value(x: float | None) -> Any:
    return int(x) if x is not None and float(x).is_integer() else x


@dataclass
class _File:
    rows: list[Row]
    columns: set[str]
    sha256: str


@dataclass
class ImportPlan:
    """Everything `store_import` writes, checked against the database as it was read.

    Made by `prepare_import` from reads only (in a read transaction: no write turn while
    every row is checked against the protocol's rules).
    """

    experiment_ref: str
    create: bool
    experiment_id: int | None  # None: created from ``new_protocol`` (``--create``)
    experiment_name: str
    new_protocol: Protocol | None
    protocol: Protocol
    by_trial: bool
    codes: list[str]
    existing_subjects: dict[str, int]
    checked: list[tuple[_Trial, list[tuple[Row, dict]], dict[str, float]]]
    derived: int
    source: str
    sha256: str
    first_line: dict[str, int]


def _read_file(text_lines: Iterable[str], problems: _Problems) -> _File:
    """Parse and check every row on its own, hashing the file as it streams by."""
    digest = hashlib.sha256()

    def hashed(lines: Iterable[str]):
        for line in lines:
            digest.update(line.encode("utf-8"))
            yield line

    rows, columns = parse_rows(hashed(text_lines), problems)
    problems.raise_if_any()
    if not rows:
        raise ImportRejected([RowProblem(2, "-", "the file has no data rows")])
    return _File(rows, columns, digest.hexdigest())


def _find_experiment(db: Session, experiment_ref: str):
    experiment = repo.get_by_name(db, experiment_ref)
    if experiment is None and experiment_ref.isdigit():
        experiment = get(db, int(experiment_ref))
    return experiment


def _group_trials(
    protocol: Protocol, experiment_name: str, rows: list[Row], by_trial: bool, problems: _Problems
) -> tuple[dict[tuple, _Trial], dict[str, int | None], int]:
    """Rows matched to the protocol's conditions and grouped into trials: by trial number where
    the file has one, else one per subject × condition. Returns the trials, the subjects in
    their session order and the derived rows skipped."""
    trials: dict[tuple, _Trial] = {}
    subject_order: dict[str, int | None] = {}
    derived = 0
    for r in rows:
        condition = _match_condition(protocol, r)
        if condition is None:
            problems.add(
                r.line,
                "m1_kg" if r.mass_law == "constant" else "mass_law",
                f"no condition of {experiment_name!r} has mass {r.mass_law} ({r.m1_kg:g}, {r.m2_kg:g}) "
                f"and box {r.size!r}",
            )
            continue
        subject_order.setdefault(r.subject, r.session)
        if by_trial and r.trial is None:
            if r.measure == "perceived_weight_kg" and (r.criterion or "").startswith("pse"):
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
    problems.raise_if_any()
    return trials, subject_order, derived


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


def prepare_import(
    db: Session, experiment_ref: str, text_lines: Iterable[str], *, create: bool, source: str = "file"
) -> ImportPlan:
    """Read and check the whole file against the experiment: only reads (`ImportRejected` names each problem)."""
    problems = _Problems()
    file = _read_file(text_lines, problems)
    experiment = _find_experiment(db, experiment_ref)
    new_protocol = None
    if experiment is None:
        if not create:
            raise Invalid("EXPERIMENT", f"{experiment_ref!r} does not exist; pass --create to create it from the file")
        new_protocol = protocol_for(file.rows, problems)
        assert new_protocol is not None
        protocol, name, experiment_id = new_protocol, experiment_ref, None
    else:
        if experiment.status == "closed":
            raise Conflict(f"experiment {experiment.name!r} is closed")
        protocol, name, experiment_id = Protocol.model_validate(experiment.protocol), experiment.name, experiment.id
    by_trial = "trial" in file.columns
    trials, subject_order, derived = _group_trials(protocol, name, file.rows, by_trial, problems)
    checked = []
    for t in trials.values():
        answers, metrics, skipped = _answers(protocol, t, problems)
        derived += skipped
        checked.append((t, answers, metrics))
    problems.raise_if_any()
    codes = sorted(subject_order, key=lambda c: (subject_order[c] is None, subject_order[c] or 0))
    first_line: dict[str, int] = {}
    for t in trials.values():
        first_line.setdefault(t.subject, t.rows[0].line if t.rows else 2)
    existing = _check_subjects(db, experiment_id, name, codes, first_line, create, problems)
    return ImportPlan(
        experiment_ref,
        create,
        experiment_id,
        name,
        new_protocol,
        protocol,
        by_trial,
        codes,
        existing,
        checked,
        derived,
        source,
        file.sha256,
        first_line,
    )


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


def _store_session(
    db: Session,
    plan: ImportPlan,
    experiment_id: int,
    code: str,
    subject_id: int,
    index: int,
    items: list,
    *,
    actor: str,
    now,
    result: ImportResult,
    progress=None,
) -> None:
    """One subject's imported session, its complete trials and their answers."""
    protocol, by_trial = plan.protocol, plan.by_trial
    numbered = sorted(items, key=lambda it: (it[0].number or 0, it[0].attempt)) if by_trial else items
    seed = derive_session_seed(protocol.order.seed, code, index)
    slots = _slots(numbered, by_trial, seed)
    schedule = Schedule(method="import", seed=seed, subject_index=index, slots=tuple(slots))
    session = ExperimentSession(
        experiment_id=experiment_id,
        subject_id=subject_id,
        subject_index=index,
        seed=seed,
        schedule=schedule.model_dump(mode="json"),
        schedule_sha256=schedule_sha256(schedule),
        status="complete",
        current_slot=(max(s.index for s in slots) + 1) if slots else 0,
        operator="person",
        created_by=actor,
        created_at=now,
        started_at=None,
        ended_at=now,
    )
    db.add(session)
    db.flush()
    result.sessions += 1
    provenance = {"source": "import", "file": plan.source, "file_sha256": plan.sha256, "imported_by": actor}
    reps = {s.index: s.repetition for s in slots}
    pending = []
    for pos, (t, answers, metrics) in enumerate(numbered):
        slot = (t.number - 1) if by_trial else pos
        trial_seed = derive_trial_seed(seed, slot)
        if t.attempt > 1:
            trial_seed = derive_trial_seed(trial_seed, t.attempt)
        trial = Trial(
            session_id=session.id,
            slot=slot,
            attempt=t.attempt,
            condition_key=t.condition["key"],
            condition=t.condition,
            repetition=reps.get(slot, 0),
            trial_seed=trial_seed,
            state="complete",
            completed_at=now,
            provenance={**provenance, "line": t.rows[0].line},
            **metrics,
        )
        db.add(trial)
        pending.append((trial, answers))
        result.metrics += len(metrics)
    db.flush()
    for trial, answers in pending:
        for r, answer in answers:
            db.add(
                Response(
                    session_id=session.id,
                    trial_id=trial.id,
                    idempotency_key=f"import-{plan.sha256[:16]}-{r.line}",
                    payload_sha256=payload_sha256(answer),
                    kind=answer["kind"],
                    criterion=answer.get("criterion"),
                    value=answer.get("value", answer.get("value_kg")),
                    reference_kg=answer.get("reference_kg"),
                    judgement=answer.get("judgement"),
                    actor=actor,
                    created_at=now,
                )
            )
            result.responses += 1
        result.trials += 1
        if progress is not None:
            progress.advance()
    db.flush()


def store_import(db: Session, plan: ImportPlan, *, actor: str, progress=None) -> ImportResult:
    """Write a checked file (`prepare_import`) in the caller's transaction, all of it or none.

    What the plan was checked against is checked again (the experiment still open, its
    subjects still without a session here), in case it changed since it was read.
    """
    problems = _Problems()
    created = False
    if plan.experiment_id is None:
        assert plan.new_protocol is not None
        experiment = experiments.create_experiment(
            db,
            ExperimentCreate(
                name=plan.experiment_ref, protocol=plan.new_protocol, description=f"Imported from {plan.source}."
            ),
            actor=actor,
        )
        created = True
    else:
        experiment = get(db, plan.experiment_id)
        if experiment is None or Protocol.model_validate(experiment.protocol) != plan.protocol:
            raise Conflict(f"experiment {plan.experiment_name!r} changed during the import; import again")
        if experiment.status == "closed":
            raise Conflict(f"experiment {experiment.name!r} is closed")
    existing = _check_subjects(db, experiment.id, experiment.name, plan.codes, plan.first_line, plan.create, problems)
    subject_ids: dict[str, int] = {}
    result = ImportResult(experiment.id, experiment.name, created)
    for code in plan.codes:
        if code in existing:
            subject_ids[code] = existing[code]
        else:
            subject_ids[code] = subjects.create_subject(db, SubjectCreate(code=code, notes="imported"), actor=actor).id
            result.subjects_created.append(code)
    now = utcnow()
    index = session_repo.count_sessions(db, experiment.id)
    by_subject: dict[str, list] = {}
    for item in plan.checked:
        by_subject.setdefault(item[0].subject, []).append(item)
    if progress is not None:
        progress.start(len(plan.checked))
    for code in plan.codes:
        _store_session(
            db,
            plan,
            experiment.id,
            code,
            subject_ids[code],
            index,
            by_subject.get(code, []),
            actor=actor,
            now=now,
            result=result,
            progress=progress,
        )
        index += 1
    if experiment.status == "draft":
        experiment.status = "active"
    result.derived_skipped = plan.derived
    db.flush()
    audit.record(
        db,
        actor=actor,
        action="experiment.import",
        entity="experiment",
        entity_id=experiment.id,
        after={
            "file": plan.source,
            "file_sha256": plan.sha256,
            "created": created,
            "subjects_created": result.subjects_created,
            "sessions": result.sessions,
            "trials": result.trials,
            "responses": result.responses,
        },
    )
    if progress is not None:
        progress.finish()
    return result


def import_long(
    db: Session,
    experiment_ref: str,
    text_lines: Iterable[str],
    *,
    create: bool,
    actor: str,
    source: str = "file",
    progress=None,
) -> ImportResult:
    """Check every row, then store the file's observations, in one session (the caller's transaction commits)."""
    plan = prepare_import(db, experiment_ref, text_lines, create=create, source=source)
    return store_import(db, plan, actor=actor, progress=progress)


def import_text(db: Session, experiment_ref: str, text: str, **kwargs) -> ImportResult:
    """:func:`import_long` over a string (tests, small uploads)."""
    return import_long(db, experiment_ref, io.StringIO(text, newline=""), **kwargs)
