"""A small fabricated study with known numbers, stored through the services (or fast, row by row)."""

from __future__ import annotations

import sqlite3
import zlib
from contextlib import closing
from pathlib import Path

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.engine import make_url

from app.db import Base, Database
from app.protocols import Protocol, get_preset
from app.sessions.models import METRIC_COLUMNS

SIZE_PLF = {"large": 3.0, "medium": 2.5, "small": 2.0}


def tiny_protocol(**overrides) -> dict:
    """2 mass sets × 3 boxes; maneuverability + descending series (6 trials a session)."""
    doc = get_preset("rahman2011-exp1").model_dump(mode="json")
    doc["mass_conditions"] = [{"kind": "constant", "m1": 0.5, "m2": 0.03}, {"kind": "constant", "m1": 2.0, "m2": 0.09}]
    doc.update(overrides)
    return doc


def metric_values(subject_index: int, condition: dict) -> dict[str, float]:
    """PLF = size base + 0.5·m1 + 0.1·subject; the other metrics follow from it."""
    plf = SIZE_PLF[condition["size"]] + 0.5 * condition["m1_kg"] + 0.1 * subject_index
    out = {name: 0.5 + 0.01 * i for i, name in enumerate(METRIC_COLUMNS)}
    out.update(peak_load_force=plf, peak_velocity=0.1 * plf, peak_acceleration=0.2 * plf)
    return out


def maneuverability_value(subject_index: int, condition: dict) -> int:
    return 2 if condition["m1_kg"] == 0.5 else -1 + (subject_index % 2)


def series_answers(subject_index: int, condition: dict, refs_desc) -> list[dict]:
    """'lighter' until reference 5 + subject % 3, then 'same' (subject 3k+2 of the large box: 'heavier')."""
    stop = 5 + subject_index % 3
    out = [{"kind": "weight_judgement", "reference_kg": r, "judgement": "lighter"} for r in refs_desc[:stop]]
    last = "heavier" if (subject_index % 3 == 2 and condition["size"] == "large") else "same"
    out.append({"kind": "weight_judgement", "reference_kg": refs_desc[stop], "judgement": last})
    return out


def answers_for(protocol: Protocol, subject_index: int, condition: dict) -> list[dict]:
    ins = protocol.instruments
    out: list[dict] = []
    if ins.maneuverability:
        out.append({"kind": "maneuverability", "value": maneuverability_value(subject_index, condition)})
    if ins.performance is not None:
        for k, c in enumerate(ins.performance.criteria):
            out.append({"kind": "performance", "criterion": c, "value": (subject_index + k) % 7 - 3})
    if ins.weight_estimation is not None:
        refs = sorted(ins.weight_estimation.references_kg, reverse=True)
        out.extend(series_answers(subject_index, condition, refs))
    return out


def fake_signals(n: int = 501, seed: int = 0) -> tuple[bytes, str]:
    from app.sessions.rig import SIGNAL_NAMES, SIGNALS_ENCODING

    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.001
    rows = [t] + [rng.normal(size=n) for _ in SIGNAL_NAMES[1:]]
    stacked = np.vstack(rows).astype(np.float32)
    return zlib.compress(stacked.tobytes(), 1), SIGNALS_ENCODING


# Fabricated studies of this process, by their arguments: a copy of the migrated template
# with the study stored through the services (SQLite; see `fabricate_study`).
_FABRICATED: dict[tuple, tuple[Path, int]] = {}
# What the stored rows follow from besides the arguments: a test may monkeypatch any of them.
_RULES = ("tiny_protocol", "metric_values", "maneuverability_value", "series_answers", "answers_for", "fake_signals")


def _sqlite_path(database) -> Path | None:
    url = make_url(database.url)
    return Path(url.database) if database.is_sqlite and url.database not in (None, "", ":memory:") else None


def _is_empty(database) -> bool:
    """No row in any table but Alembic's: the database is still the migrated template."""
    with database.unit_of_work(write=False) as db:
        return not any(db.scalar(select(func.count()).select_from(table)) for table in Base.metadata.sorted_tables)


def fabricate_study(database, **kwargs) -> int:
    """Create an experiment with complete sessions (`store_study`); returns its id.

    Into a database that is still the empty template (SQLite), the study is copied from
    a database of its own where this process stored the same study once: every rule of
    the real path ran for it, and the test gets the rows a fresh fabrication gives (its
    ids included), at the cost of a page copy instead of a few hundred service calls.
    """
    path = _sqlite_path(database)
    if path is None or not _is_empty(database):
        return store_study(database, **kwargs)
    key = (repr(sorted(kwargs.items())), *(globals()[name] for name in _RULES))
    if key not in _FABRICATED:
        stored = path.parent.parent / f"fabricated-{len(_FABRICATED)}.db"
        _copy(path, stored)  # the empty template, as this test got it
        scratch = Database(f"sqlite:///{stored}")
        try:
            experiment_id = store_study(scratch, **kwargs)
        finally:
            scratch.dispose()
        _FABRICATED[key] = (stored, experiment_id)
    stored, experiment_id = _FABRICATED[key]
    _copy(stored, path)
    return experiment_id


def _copy(source: Path, target: Path) -> None:
    """Copy an SQLite database page by page (the backup API: safe while ``target`` is open)."""
    with closing(sqlite3.connect(source)) as src, closing(sqlite3.connect(target)) as dst:
        src.backup(dst)


def store_study(
    database,
    *,
    name: str = "Study",
    protocol: dict | None = None,
    n_subjects: int = 3,
    code_prefix: str = "S",
    signals: bool = False,
    signal_samples: int = 501,
    metric_scale: float = 1.0,
) -> int:
    """Create an experiment with ``n_subjects`` complete sessions; returns its id.

    Every account that exists already is an owner of it.

    Trials are filled in as a rig run would (metrics, state awaiting_responses) and
    answered through the responses service, so every rule of the real path applies.
    """
    from sqlalchemy import select

    from app.accounts.models import User
    from app.experiments import members
    from app.experiments import service as experiments
    from app.experiments.schemas import ExperimentCreate
    from app.responses import service as responses
    from app.sessions import repository as srepo
    from app.sessions import service as sessions
    from app.sessions.schemas import SessionCreate
    from app.subjects import service as subjects
    from app.subjects.schemas import Consent, SubjectCreate

    doc = protocol or tiny_protocol()
    with database.unit_of_work() as db:
        exp = experiments.create_experiment(
            db, ExperimentCreate(name=name, protocol=Protocol.model_validate(doc)), actor="test"
        )
        # every account that exists by now owns the study: these are tests of the data, not of access
        for user_id in db.scalars(select(User.id)):
            members.add(db, exp.id, user_id, "owner", actor="test")
        proto = Protocol.model_validate(exp.protocol)
        exp_id = exp.id
        for i in range(n_subjects):
            code = f"{code_prefix}{i + 1:02d}"
            subj = subjects.get_by_code(db, code) or subjects.create_subject(
                db, SubjectCreate(code=code, consent=Consent(by="test")), actor="test"
            )
            sess = sessions.create_session(db, exp_id, SessionCreate(subject_id=subj.id), actor="test")
            for trial in srepo.trials_of(db, sess.id):
                trial.state = "awaiting_responses"
                for k, v in metric_values(i, trial.condition).items():
                    setattr(trial, k, v * metric_scale)
                if signals:
                    trial.signals, trial.signals_encoding = fake_signals(signal_samples, seed=trial.id)
                    trial.n_samples = signal_samples
                db.flush()
                for n, answer in enumerate(answers_for(proto, i, trial.condition)):
                    responses.submit_answer(db, trial.id, answer, key=f"fab-{trial.id}-{n}", actor="test")
    return exp_id
