"""Every export format, parsed back and checked against what is stored."""

from __future__ import annotations

import csv
import io
import json
import zipfile

import numpy as np
import pytest

from app.exports import formats
from app.exports.records import FIDELITY_MEASURES, LONG_COLUMNS
from app.sessions.models import METRIC_COLUMNS
from app.sessions.rig import SIGNAL_NAMES, decode_signals


def export(database, experiment_id, fmt, **kw) -> bytes:
    return b"".join(formats.stream(database, experiment_id, fmt, **kw))


def test_long_columns_rows_and_values(database, study):
    rows = list(csv.DictReader(io.StringIO(export(database, study, "long").decode())))
    assert list(rows[0]) == list(LONG_COLUMNS)
    # 3 subjects × 6 trials × (1 maneuverability + judgements + 1 perceived weight + 10 metrics).
    per_trial = {}
    for r in rows:
        per_trial.setdefault((r["subject"], r["trial"]), []).append(r)
    assert len(per_trial) == 18
    assert {r["measure"] for r in rows} == {
        "maneuverability",
        "weight_judgement",
        "perceived_weight_kg",
        *METRIC_COLUMNS,
    }
    plf = [
        r
        for r in rows
        if r["subject"] == "S02" and r["measure"] == "peak_load_force" and r["size"] == "large" and r["m1_kg"] == "0.5"
    ]
    assert len(plf) == 1 and float(plf[0]["value"]) == pytest.approx(3.25 + 0.1) and plf[0]["unit"] == "N"
    man = [r for r in rows if r["measure"] == "maneuverability"]
    assert {r["value"] for r in man} <= {"2", "-1", "0"} and all(r["unit"] == "score" for r in man)
    judged = [r for r in rows if r["measure"] == "weight_judgement" and r["subject"] == "S01" and r["trial"] == "1"]
    assert [r["value"] for r in judged] == ["0.1", "0.09", "0.08", "0.07", "0.06", "0.05"]
    assert [r["criterion"] for r in judged] == ["lighter"] * 5 + ["same"]
    assert all(r["experiment"] == "Study" and r["attempt"] == "1" and r["mass_law"] == "constant" for r in rows)


def test_wide_one_row_per_subject(database, study):
    rows = list(csv.reader(io.StringIO(export(database, study, "wide").decode())))
    header, body = rows[0], rows[1:]
    assert header[:2] == ["subject", "session"] and [r[0] for r in body] == ["S01", "S02", "S03"]
    assert len(header) == 2 + 6 * (1 + 1 + len(METRIC_COLUMNS) + len(FIDELITY_MEASURES))
    col = header.index("peak_load_force__m1_2.0_m2_0.09_small")
    assert [float(r[col]) for r in body] == pytest.approx([3.0, 3.1, 3.2])
    col = header.index("perceived_weight_kg__m1_0.5_m2_0.03_large")
    assert [float(r[col]) for r in body] == pytest.approx([0.05, 0.04, 0.035])


def test_json_is_the_whole_experiment_without_notes_unless_asked(database, study):
    from app.subjects import service as subjects

    with database.unit_of_work() as db:
        subjects.get_by_code(db, "S01").notes = "private remark"
    doc = json.loads(export(database, study, "json"))
    assert doc["format"] == "assistlab.experiment" and doc["experiment"]["name"] == "Study"
    assert doc["protocol"]["mass_conditions"][0]["m1"] == 0.5
    assert [s["code"] for s in doc["subjects"]] == ["S01", "S02", "S03"]
    assert "notes" not in doc["subjects"][0] and "private remark" not in json.dumps(doc)
    s = doc["sessions"][0]
    assert len(s["schedule_sha256"]) == 64 and len(s["schedule"]["slots"]) == 6 and len(s["trials"]) == 6
    t = s["trials"][0]
    assert t["state"] == "complete" and t["metrics"]["peak_load_force"] > 0 and t["responses"][0]["kind"]
    assert "provenance" in t and "provenance" in doc
    with_notes = json.loads(export(database, study, "json", include_notes=True))
    assert with_notes["subjects"][0]["notes"] == "private remark"


def test_signals_zip_streams_one_csv_per_attempt(database, study):
    chunks = list(formats.stream(database, study, "signals"))
    assert len(chunks) > 18  # written trial by trial, not built at the end
    zf = zipfile.ZipFile(io.BytesIO(b"".join(chunks)))
    assert zf.testzip() is None
    names = [n for n in zf.namelist() if n.startswith("sub-")]
    assert len(names) == 18 and names[0] == "sub-S01/trial-001_attempt-1.csv"
    index = list(csv.DictReader(io.StringIO(zf.read("index.csv").decode())))
    assert [r["file"] for r in index] == names
    from app.sessions import repository as srepo

    with database.unit_of_work(write=False) as db:
        trial = srepo.trials_of(db, 1)[0]
        stored = decode_signals(trial.signals, trial.signals_encoding)
    table = np.loadtxt(io.StringIO(zf.read(names[0]).decode()), delimiter=",", skiprows=1, dtype=np.float64)
    header = zf.read(names[0]).decode().splitlines()[0].split(",")
    assert header == list(SIGNAL_NAMES)
    for i, name in enumerate(SIGNAL_NAMES):
        np.testing.assert_array_equal(table[:, i].astype(np.float32), stored[name])  # exact: %.9g


def test_bids_layout_and_sidecars(database, study):
    zf = zipfile.ZipFile(io.BytesIO(export(database, study, "bids")))
    names = set(zf.namelist())
    assert {"dataset_description.json", "participants.tsv", "participants.json"} <= names
    desc = json.loads(zf.read("dataset_description.json"))
    assert desc["Name"] == "Study" and desc["BIDSVersion"]
    for code in ("S01", "S02", "S03"):
        stem = f"sub-{code}/beh/sub-{code}_task-Study_beh"
        table = list(csv.DictReader(io.StringIO(zf.read(stem + ".tsv").decode()), delimiter="\t"))
        sidecar = json.loads(zf.read(stem + ".json"))
        assert len(table) == 6
        assert set(table[0]) == set(sidecar)  # every column is described
        assert all("Description" in v for v in sidecar.values())
        assert table[0]["perceived_weight_note"] == "n/a"
    participants = list(csv.DictReader(io.StringIO(zf.read("participants.tsv").decode()), delimiter="\t"))
    assert [p["participant_id"] for p in participants] == ["sub-S01", "sub-S02", "sub-S03"]


def test_zip_writer_never_seeks():
    sink = formats._Sink()
    with zipfile.ZipFile(sink, mode="w") as zf:
        zf.writestr("a.txt", b"x" * 1000)
    assert not hasattr(sink, "seek") and not hasattr(sink, "tell")
    assert zipfile.ZipFile(io.BytesIO(sink.drain())).read("a.txt") == b"x" * 1000


def test_signal_numbers_read_back_exactly_for_every_float32():
    rng = np.random.default_rng(5)
    bits = rng.integers(0, 2**32, size=100_000, dtype=np.uint64).astype(np.uint32).view(np.float32)
    values = np.concatenate(
        [bits[np.isfinite(bits)], np.array([0.0, -0.0, 1e-45, 3.4028235e38, 1.0, 0.1], dtype=np.float32)]
    )
    cells = formats._scientific_cells(values)
    text = cells[:, :15].tobytes().decode()
    back = np.array([float(text[i : i + 15]) for i in range(0, len(text), 15)]).astype(np.float32)
    np.testing.assert_array_equal(back.view(np.uint32), values.view(np.uint32))


def test_signals_with_nan_fall_back_to_exact_text():
    from app.sessions.rig import SIGNAL_NAMES

    sig = {n: np.array([0.5, np.nan, 1.25], dtype=np.float32) for n in SIGNAL_NAMES}
    lines = formats.signals_csv(sig).decode().splitlines()
    assert lines[0] == ",".join(SIGNAL_NAMES) and lines[2].split(",")[0] == "nan" and lines[3].startswith("1.25,")
