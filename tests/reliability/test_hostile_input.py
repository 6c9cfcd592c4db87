"""Hostile and malformed input: a clear 4xx (or CLI error) with the reason, nothing half-stored.

tests/test_http.py has the basic 413 and 422 cases; these go further: bodies that lie
about their size or stream without one, content types the API does not speak, protocol
files that are garbage, huge or nested deep enough to break a recursive parser, and
CSV imports that are not CSV, not UTF-8 or contain NUL bytes.
"""

from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from app.audit.models import AuditEvent
from app.experiments.models import Experiment
from app.main import create_app
from app.responses.models import Response
from app.sessions.models import ExperimentSession, Trial
from app.subjects.models import Subject
from tests.conftest import make_user
from tests.sessions.helpers import small_protocol

TABLES = (Experiment, Subject, ExperimentSession, Trial, Response, AuditEvent)


def _counts(database) -> dict[str, int]:
    with database.unit_of_work(write=False) as s:
        return {t.__tablename__: s.scalar(select(func.count()).select_from(t)) for t in TABLES}


@pytest.fixture
def small_limit_api(settings, database):
    """The app with a 4 KiB body limit, authenticated by bearer token."""
    app = create_app(settings.model_copy(update={"max_body_bytes": 4096}), database=database)
    token = make_user(database)
    with TestClient(app) as client:
        client.headers["Authorization"] = f"Bearer {token}"
        yield client


def _assert_error(r, status: int, *needles: str) -> None:
    assert r.status_code == status, (r.status_code, r.text[:500])
    body = r.json()
    assert set(body) >= {"detail", "code", "errors"}, body
    for needle in needles:
        assert needle in body["detail"], body["detail"]


# -- oversized bodies ----------------------------------------------------------------


def test_declared_oversized_body_is_413_and_nothing_stored(small_limit_api, database):
    before = _counts(database)
    body = json.dumps({"name": "x", "protocol": small_protocol(description="y" * 8000)})
    r = small_limit_api.post("/api/v1/experiments", content=body, headers={"content-type": "application/json"})
    _assert_error(r, 413, "at most 4096 bytes")
    assert _counts(database) == before


def test_streamed_oversized_body_without_length_is_413_and_nothing_stored(small_limit_api, database):
    """A chunked body (no Content-Length) is counted as it arrives, not trusted."""
    before = _counts(database)

    def chunks():
        yield b'{"code": "S01", "notes": "'
        for _ in range(10):
            yield b"z" * 1000
        yield b'"}'

    r = small_limit_api.post("/api/v1/subjects", content=chunks(), headers={"content-type": "application/json"})
    _assert_error(r, 413, "at most 4096 bytes")
    assert _counts(database) == before


def test_lying_content_length_is_refused(small_limit_api, database):
    """A body longer than its declared length must not slip past the limit."""
    before = _counts(database)
    r = small_limit_api.post(
        "/api/v1/subjects",
        content=b'{"code": "S01", "notes": "' + b"z" * 9000 + b'"}',
        headers={"content-type": "application/json", "content-length": "20"},
    )
    assert 400 <= r.status_code < 500, r.status_code
    assert _counts(database) == before


# -- content types ---------------------------------------------------------------------


@pytest.mark.parametrize(
    "content_type, body",
    [
        ("text/plain", b'{"code": "S01"}'),
        ("application/xml", b"<subject><code>S01</code></subject>"),
        ("application/x-www-form-urlencoded", b"code=S01"),
        (
            "multipart/form-data; boundary=xx",
            b"--xx\r\nContent-Disposition: form-data; name=code\r\n\r\nS01\r\n--xx--\r\n",
        ),
        ("application/json", b'{"code": "S01"'),  # truncated
        ("application/json", b'["S01"]'),  # JSON, but not an object
        ("application/json", b""),  # empty
    ],
)
def test_a_body_the_api_does_not_speak_is_422_naming_the_body(api, database, content_type, body):
    before = _counts(database)
    r = api.post("/api/v1/subjects", content=body, headers={"content-type": content_type})
    _assert_error(r, 422)
    assert r.json()["detail"]
    assert _counts(database) == before


def test_json_body_that_is_not_utf8_is_a_4xx(api, database):
    # FastAPI answers 400 "There was an error parsing the body" (it maps only JSONDecodeError
    # to 422); a clear 4xx, though it does not say what was wrong with it.
    before = _counts(database)
    r = api.post("/api/v1/subjects", content=b"\xff\xfe{\x00}", headers={"content-type": "application/json"})
    assert r.status_code in (400, 422), r.text
    assert r.json()["detail"]
    assert _counts(database) == before


def test_deeply_nested_json_body_is_a_4xx(api, database):
    before = _counts(database)
    deep = b'{"code": "S01", "notes": ' + b"[" * 100_000 + b"]" * 100_000 + b"}"
    r = api.post("/api/v1/subjects", content=deep, headers={"content-type": "application/json"})
    assert 400 <= r.status_code < 500, (r.status_code, r.text[:300])
    assert _counts(database) == before


# -- protocol files --------------------------------------------------------------------


def _validate(api, payload: bytes, filename="p.json"):
    return api.post("/api/v1/protocols/validate", files={"file": (filename, payload, "application/json")})


@pytest.mark.parametrize(
    "payload, needle",
    [
        (b"", "file is not valid JSON"),
        (b"\x00\x01\x02garbage", "file is not valid JSON"),
        (b"\xff\xfe\xfd", "file is not valid JSON"),
        (b"[1, 2, 3]", ""),
        (b'"a string"', ""),
        (b"null", ""),
        (b'{"title": "x"}', ""),
        (
            json.dumps({**small_protocol(), "mass_conditions": [{"kind": "constant", "m1": -1, "m2": 0.03}]}).encode(),
            "must be > 0",
        ),
        (json.dumps({**small_protocol(), "repetitions": 10**12}).encode(), "repetitions"),
        (json.dumps({**small_protocol(), "extra": {"a": [1] * 1000}}).encode(), "extra"),
    ],
)
def test_garbage_protocol_files_are_422_with_the_reason(api, database, payload, needle):
    before = _counts(database)
    r = _validate(api, payload)
    _assert_error(r, 422, needle)
    assert _counts(database) == before


def test_huge_protocol_file_is_refused(api, database):
    before = _counts(database)
    huge = json.dumps({**small_protocol(), "description": "d" * 1_200_000}).encode()
    r = _validate(api, huge)
    _assert_error(r, 422, "at most 1 MB")
    assert _counts(database) == before


def test_protocol_file_over_the_body_limit_is_413(api, database, settings):
    r = _validate(api, b"[" + b"0," * (settings.max_body_bytes // 2) + b"0]")
    _assert_error(r, 413)


def test_protocol_upload_without_a_file_is_422_naming_it(api):
    r = api.post("/api/v1/protocols/validate", data={"nothing": "here"})
    _assert_error(r, 422, "file")
    r = api.post("/api/v1/protocols/validate", json=small_protocol())
    _assert_error(r, 422, "file")


@pytest.mark.parametrize("depth", [200, 5_000, 100_000])
def test_deeply_nested_protocol_file_is_422(api, database, depth):
    """A recursion bomb must be a clear 422 at any depth, never a 500."""
    before = _counts(database)
    nested = b'{"title": "x", "extra": ' + b"[" * depth + b"]" * depth + b"}"
    r = _validate(api, nested)
    _assert_error(r, 422)
    assert _counts(database) == before


# -- CSV imports (assistlab import) ---------------------------------------------------------


@pytest.fixture
def cli(database_url, tmp_path, monkeypatch, capsys):
    """Run `assistlab ...` in-process against this test's database; returns (exit code, stderr)."""
    from app.cli import main
    from app.config import get_settings

    monkeypatch.setenv("ASSISTLAB_DATABASE_URL", database_url)
    monkeypatch.setenv("ASSISTLAB_DATA_DIR", str(tmp_path / "data"))
    monkeypatch.setenv("ASSISTLAB_ENVIRONMENT", "test")
    get_settings.cache_clear()

    def run(*args: str) -> tuple[int, str]:
        code = main(list(args))
        return code, capsys.readouterr().err

    yield run
    get_settings.cache_clear()


GOOD_HEADER = "subject,m1_kg,m2_kg,size,measure,value\n"
GOOD_ROW = "S01,0.5,0.03,medium,peak_load_force,4.2\n"


@pytest.mark.parametrize(
    "name, payload, needle",
    [
        ("empty", b"", "empty"),
        ("header only", GOOD_HEADER.encode(), "no data rows"),
        ("not CSV", b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", "not UTF-8"),
        ("not UTF-8", (GOOD_HEADER + "S01,0.5,0.03,m\xe9dium,peak_load_force,4.2\n").encode("latin-1"), "not UTF-8"),
        ("NUL byte", (GOOD_HEADER + "S01,0.5,0.03,medium,peak_load_force,4\x002\n").encode(), ""),
        ("ragged row", (GOOD_HEADER + "S01,0.5\n").encode(), "cells"),
        ("unterminated quote", (GOOD_HEADER + 'S01,0.5,0.03,"medium,peak_load_force,4.2\n').encode(), ""),
        ("giant field", (GOOD_HEADER + "S01,0.5,0.03,medium,peak_load_force," + "9" * 200_000 + "\n").encode(), ""),
        ("NaN value", (GOOD_HEADER + "S01,nan,0.03,medium,peak_load_force,4.2\n").encode(), "m1_kg"),
        (
            "good row then a bad one",
            (GOOD_HEADER + GOOD_ROW + "S02,0.5,0.03,medium,peak_load_force,abc\n").encode(),
            "line 3, column value: must be a number",
        ),
    ],
)
def test_malformed_csv_import_is_refused_with_the_reason_and_stores_nothing(
    cli, database, tmp_path, name, payload, needle
):
    path = tmp_path / "data.csv"
    path.write_bytes(payload)
    before = _counts(database)
    code, err = cli("import", "Imported", str(path), "--create")
    assert code != 0, err
    assert err.startswith("error: ") and "Traceback" not in err, err
    assert needle in err, err
    assert _counts(database) == before
