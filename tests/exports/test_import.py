"""Import of the long format: validation by line and column, all or nothing, and the round trip."""

from __future__ import annotations

import pytest
from sqlalchemy import func, select

from app.experiments.models import Experiment
from app.exports import formats
from app.exports.importer import ImportRejected, import_text
from app.responses.models import Response
from app.sessions.models import ExperimentSession, Trial
from app.subjects.models import Subject

HEADER = "subject,m1_kg,m2_kg,size,measure,value\n"


def counts(database):
    with database.unit_of_work(write=False) as db:
        return tuple(
            db.scalar(select(func.count()).select_from(m))
            for m in (Experiment, Subject, ExperimentSession, Trial, Response)
        )


def run_import(database, text, name="Legacy", create=True):
    return import_text(database, name, text, create=create, actor="test")


def long_of(database, experiment_id) -> bytes:
    return b"".join(formats.stream(database, experiment_id, "long"))


def test_round_trip_export_import_export_gives_the_same_file(database, study, empty_database):
    first = long_of(database, study)
    result = run_import(empty_database, first.decode(), name="Study")
    assert (result.sessions, result.trials, result.created_experiment) == (3, 18, True)
    assert long_of(empty_database, result.experiment_id) == first


def test_minimal_columns_create_experiment_subjects_and_analysis(database):
    text = HEADER + "".join(
        f"P{s},0.5,0.03,{size},peak_load_force,{2 + s + k}\nP{s},0.5,0.03,{size},maneuverability,{s % 2}\n"
        f"P{s},0.5,0.03,{size},perceived_weight_kg,0.0{4 + k}\n"
        for s in (1, 2, 3)
        for k, size in enumerate(("large", "small"))
    )
    result = run_import(database, text)
    assert result.subjects_created == ["P1", "P2", "P3"] and result.trials == 6
    from app.exports.records import resolve_experiment
    from app.protocols import Protocol
    from app.reports.service import analyze

    with database.unit_of_work(write=False) as db:
        experiment = resolve_experiment(db, "Legacy")
        protocol = Protocol.model_validate(experiment.protocol)
        assert [m.kind for m in protocol.mass_conditions] == ["constant"]  # no mass_law column
        assert [b.name for b in protocol.box_sizes] == ["large", "small"]
        trial = db.scalars(select(Trial)).first()
        assert trial.state == "complete" and trial.provenance["source"] == "import"
        out = analyze(db, experiment).as_json()
    plf = [r for r in out["summaries"] if r["measure"] == "peak_load_force" and r["size"] == "small"][0]
    assert plf["mean"] == pytest.approx(5.0) and plf["n"] == 3  # 2 + s + 1, s = 1..3
    assert {r.kind for r in _responses(database)} == {"maneuverability", "weight_estimate"}


def _responses(database):
    with database.unit_of_work(write=False) as db:
        return list(db.scalars(select(Response)))


@pytest.mark.parametrize(
    "row, line, column, reason",
    [
        ("S1,0.5,0.03,large,peak_load_force,abc", 3, "value", "must be a number"),
        ("S1,0.5,0.03,large,grip,1", 3, "measure", "must be one of"),
        ("S1,-1,0.03,large,peak_load_force,1", 3, "m1_kg", "must be a number of kg"),
        ("S1,0.5,0.03,large,maneuverability,7", 3, "value", "must be an integer from -2 to 2"),
        ("S 1,0.5,0.03,large,peak_load_force,1", 3, "subject", "must be a subject code"),
        ("S1,0.5,0.03,large,peak_load_force,", 3, "value", "is required"),
    ],
)
def test_a_bad_row_is_named_and_nothing_is_stored(database, row, line, column, reason):
    before = counts(database)
    with pytest.raises(ImportRejected) as err:
        run_import(database, HEADER + "S1,0.5,0.03,large,peak_load_force,2.5\n" + row + "\n")
    problem = err.value.problems[0]
    assert (problem.line, problem.column) == (line, column) and reason in problem.reason
    assert counts(database) == before


def test_missing_column_and_unknown_condition(database, study):
    with pytest.raises(ImportRejected) as err:
        run_import(database, "subject,m1_kg,size,measure,value\nS1,0.5,large,peak_load_force,1\n")
    assert (err.value.problems[0].line, err.value.problems[0].column) == (1, "m2_kg")
    before = counts(database)
    text = HEADER + "N1,0.5,0.03,large,peak_load_force,2\nN1,1.5,0.03,large,peak_load_force,2\n"
    with pytest.raises(ImportRejected) as err:
        run_import(database, text, name="Study", create=True)
    p = err.value.problems[0]
    assert (p.line, p.column) == (3, "m1_kg") and "no condition" in p.reason
    assert counts(database) == before  # not even subject N1


def test_existing_experiment_without_create_needs_known_subjects(database, study):
    before = counts(database)
    with pytest.raises(ImportRejected) as err:
        run_import(database, HEADER + "NEW,0.5,0.03,large,peak_load_force,2\n", name="Study", create=False)
    assert err.value.problems[0].column == "subject" and "--create" in err.value.problems[0].reason
    with pytest.raises(ImportRejected) as err:  # S01 already has a session in Study
        run_import(database, HEADER + "S01,0.5,0.03,large,peak_load_force,2\n", name="Study", create=False)
    assert "already has a session" in err.value.problems[0].reason
    assert counts(database) == before


def test_series_rules_apply_to_imported_judgements(database, study):
    text = (
        "subject,m1_kg,m2_kg,size,measure,criterion,value\n"
        "N1,0.5,0.03,large,weight_judgement,lighter,0.1\n"
        "N1,0.5,0.03,large,weight_judgement,same,0.08\n"
    )  # Study's series: 0.09 comes second
    with pytest.raises(ImportRejected) as err:
        run_import(database, text, name="Study")
    p = err.value.problems[0]
    assert (p.line, p.column) == (3, "value") and "current reference" in p.reason
    result = run_import(database, text.replace("same,0.08", "same,0.09"), name="Study")
    assert result.responses == 2 and result.subjects_created == ["N1"]
