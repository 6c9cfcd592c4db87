"""`assistlab import` checks the file without the writers' turn: a live session writes while
the rows are checked; only the staged batches and the publish take the turn. A failing row
still leaves nothing."""

from __future__ import annotations

import pytest
from sqlalchemy import func, select

from app.exports import importer
from app.sessions.models import Trial
from app.subjects import service as subjects
from app.subjects.models import Subject
from app.subjects.schemas import SubjectCreate
from tests.support.writes import watching_writes

HEADER = "subject,m1_kg,m2_kg,size,measure,value,trial\n"
SUBJECTS = 40
TRIALS = 25


def _file(bad_line_at: int | None = None) -> list[str]:
    lines = [HEADER]
    for s in range(SUBJECTS):
        for t in range(1, TRIALS + 1):
            lines.append(f"P{s:03d},0.5,0.03,large,maneuverability,{(s + t) % 5 - 2},{t}\n")
            lines.append(f"P{s:03d},0.5,0.03,large,peak_load_force,{2 + t / 10},{t}\n")
    if bad_line_at is not None:
        subject = (bad_line_at - 1) // (2 * TRIALS)  # among that subject's rows: a subject's rows come together
        lines.insert(bad_line_at, f"P{subject:03d},0.5,0.03,large,maneuverability,9,99\n")  # 9 is off the scale
    return lines


def _import(database, lines, **kwargs):
    """What the CLI does: check the rows, stage them in short write transactions, publish."""
    return importer.import_long(
        database, "Imported", lambda: iter(lines), create=True, source="big.csv", actor="cli", **kwargs
    )


def test_rows_are_checked_while_other_connections_write(database, monkeypatch):
    checked = [0]
    real = importer._answers

    def answers_while_writing(*args, **kwargs):
        checked[0] += 1
        if checked[0] % 200 == 1:  # now and then a live session writes: it must get its turn at once
            with database.unit_of_work() as db:
                subjects.create_subject(db, SubjectCreate(code=f"LIVE{checked[0]}"), actor="live")
        return real(*args, **kwargs)

    monkeypatch.setattr(importer, "_answers", answers_while_writing)
    with watching_writes(database.engine) as watch:
        result = _import(database, _file())
        assert watch.begun >= 1 + SUBJECTS * TRIALS // 200
    assert (result.sessions, result.trials) == (SUBJECTS, SUBJECTS * TRIALS)
    with database.unit_of_work(write=False) as db:
        assert db.scalar(select(func.count()).select_from(Subject).where(Subject.code.like("LIVE%"))) == 5
        assert db.scalar(select(func.count()).select_from(Trial)) == SUBJECTS * TRIALS


def test_a_failing_row_leaves_nothing(database):
    with pytest.raises(importer.ImportRejected) as err:
        _import(database, _file(bad_line_at=700))
    assert err.value.problems[0].line == 701 and err.value.problems[0].column == "value"
    with database.unit_of_work(write=False) as db:
        assert db.scalar(select(func.count()).select_from(Trial)) == 0
        assert db.scalar(select(func.count()).select_from(Subject)) == 0
