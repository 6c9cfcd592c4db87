"""Hostile text and numbers: NUL characters, control characters in names, spreadsheet formulas
in exports, and rig or protocol numbers outside any physical range.

Each is a clear 422 naming the field (on SQLite and PostgreSQL alike: PostgreSQL cannot
store a NUL and answered 500), or, for exports, a cell no spreadsheet runs as a formula.
"""

from __future__ import annotations

import csv
import io
import json

import pytest
from fastapi.testclient import TestClient

from app.exports.formats import spreadsheet_safe
from app.main import create_app
from tests.exports.helpers import fabricate_study
from tests.reliability.test_hostile_input import _assert_error, _counts
from tests.sessions.helpers import make_session, small_protocol


@pytest.fixture
def signed_in(app, database):
    """A client signed in with a password (tokens are minted only so), CSRF header set."""
    from tests.conftest import make_user

    make_user(database, "signedin", password="signed-in-password")
    with TestClient(app) as c:
        login = c.post("/api/v1/auth/login", json={"username": "signedin", "password": "signed-in-password"})
        c.headers["X-CSRF-Token"] = login.json()["csrf_token"]
        yield c


def _client_for(path: str, api, signed_in):
    return signed_in if path == "/api/v1/tokens" else api


def _field_named(r, field: str) -> None:
    assert r.status_code == 422, (r.status_code, r.text[:300])
    body = r.json()
    assert [e["field"] for e in body["errors"]] == [field], body
    assert body["detail"].startswith(field + " "), body["detail"]


# -- NUL characters ----------------------------------------------------------------------


@pytest.mark.parametrize(
    "path, body, field",
    [
        ("/api/v1/subjects", {"code": "S01", "notes": "a\x00b"}, "notes"),
        ("/api/v1/experiments", {"name": "E\x00", "preset": "rahman2011-exp1"}, "name"),
        ("/api/v1/experiments", {"name": "E", "protocol": small_protocol(title="t\x00")}, "protocol.title"),
        ("/api/v1/tokens", {"name": "script\x00"}, "name"),
        ("/api/v1/subjects", {"code": "S01", "consent": {"by": "\x00"}}, "consent.by"),
        ("/api/v1/subjects", {"code": "S01", "na\x00me": 1}, "na\x00me"),
    ],
)
def test_a_nul_in_a_json_field_is_422_naming_it_and_stores_nothing(api, signed_in, database, path, body, field):
    before = _counts(database)
    _field_named(_client_for(path, api, signed_in).post(path, json=body), field)
    assert _counts(database) == before


def test_a_nul_in_the_anonymous_login_is_422(client):
    r = client.post("/api/v1/auth/login", json={"username": "ali\x00ce", "password": "whatever-password"})
    _field_named(r, "username")
    r = client.post("/login", data={"username": "alice", "password": "pass\x00word"}, follow_redirects=False)
    _field_named(r, "password")


def test_a_nul_in_a_query_parameter_or_a_multipart_form_is_422(api, database):
    _field_named(api.get("/api/v1/experiments/1/export", params={"format": "long\x00"}), "format")
    before = _counts(database)
    r = api.post(
        "/api/v1/protocols/validate",
        data={"note": "x\x00"},
        files={"file": ("p.json", json.dumps(small_protocol()).encode(), "application/json")},
    )
    _field_named(r, "note")
    assert _counts(database) == before


def test_a_nul_in_a_patch_or_a_protocol_file_is_422(api, database):
    s = make_session(api)
    r = api.patch(f"/api/v1/experiments/{s['experiment_id']}", json={"description": "x\x00y"})
    _field_named(r, "description")
    # a protocol file's content is parsed by its reader, which refuses the NUL itself
    payload = json.dumps(small_protocol(description="d\x00")).encode()
    r = api.post("/api/v1/protocols/validate", files={"file": ("p.json", payload, "application/json")})
    _assert_error(r, 422, "description")


def test_a_nul_in_a_page_form_is_422(settings, database):
    from tests.conftest import make_user

    make_user(database, "pageuser", password="page-user-password")
    with TestClient(create_app(settings, database=database)) as c:
        login = c.post("/api/v1/auth/login", json={"username": "pageuser", "password": "page-user-password"})
        csrf = login.json()["csrf_token"]
        before = _counts(database)
        r = c.post("/subjects", data={"csrf_token": csrf, "code": "S09", "notes": "n\x00"}, follow_redirects=False)
        _field_named(r, "notes")
        r = c.post(
            "/experiments/new",
            data={"csrf_token": csrf, "name": "E\x00", "source": "preset", "preset": "rahman2011-exp1"},
            files={"protocol_file": ("", b"", "application/json")},
            follow_redirects=False,
        )
        _field_named(r, "name")
        assert _counts(database) == before


# -- control characters in names -----------------------------------------------------------


@pytest.mark.parametrize(
    "path, body, field",
    [
        ("/api/v1/experiments", {"name": "tab\tname", "preset": "rahman2011-exp1"}, "name"),
        ("/api/v1/experiments", {"name": "bell\x07", "preset": "rahman2011-exp1"}, "name"),
        ("/api/v1/experiments", {"name": "evil\u202etxt.exe", "preset": "rahman2011-exp1"}, "name"),
        ("/api/v1/tokens", {"name": "\x1b[31mred"}, "name"),
        ("/api/v1/subjects", {"code": "S01", "consent": {"by": "Dr\tX"}}, "consent.by"),
        ("/api/v1/subjects", {"code": "S01", "notes": "escape \x1b[2J"}, "notes"),
    ],
)
def test_control_characters_in_names_are_refused(api, signed_in, database, path, body, field):
    before = _counts(database)
    r = _client_for(path, api, signed_in).post(path, json=body)
    _field_named(r, field)
    assert "control characters" in r.json()["detail"]
    assert _counts(database) == before


def test_free_text_keeps_its_line_breaks_and_tabs(api):
    r = api.post("/api/v1/subjects", json={"code": "S01", "notes": "line 1\nline 2\tindented\r\n"})
    assert r.status_code == 201, r.text
    assert r.json()["notes"] == "line 1\nline 2\tindented\r\n"


# -- spreadsheet formulas in exports ------------------------------------------------------


def test_spreadsheet_safe_neutralises_text_and_keeps_numbers():
    for text in ("=HYPERLINK(1)", "+1+1", "-1+cmd", "@SUM(A1)", "\tx", "\rx", "-", "=", "-inf x"):
        assert spreadsheet_safe(text) == "'" + text
    for number in ("-0.5", "-2", "+3", "-1e-05", "1.5E+10", "-inf", "-.5", "plain", "", "0"):
        assert spreadsheet_safe(number) == number
    assert spreadsheet_safe(-1.5) == -1.5 and spreadsheet_safe(None) is None


def _csv_rows(text: str, delimiter: str = ",") -> list[list[str]]:
    return list(csv.reader(io.StringIO(text), delimiter=delimiter))


def test_an_experiment_named_like_a_formula_is_neutralised_in_every_csv(api, database):
    import zipfile

    name = '=HYPERLINK("http://evil.example","x")'
    experiment_id = fabricate_study(database, name=name, n_subjects=2, signals=True)
    long = _csv_rows(api.get(f"/api/v1/experiments/{experiment_id}/export", params={"format": "long"}).text)
    header, rows = long[0], long[1:]
    assert rows and {r[header.index("experiment")] for r in rows} == {"'" + name}
    values = [r[header.index("value")] for r in rows]
    negative = [v for v in values if v.startswith("-")]
    assert negative and all(float(v) < 0 for v in negative)  # negative ratings stay numbers
    assert not any(cell and cell[0] in "=+@\t\r" for r in rows for cell in r)

    wide = _csv_rows(api.get(f"/api/v1/experiments/{experiment_id}/export", params={"format": "wide"}).text)
    assert any(cell.startswith("-") and float(cell) < 0 for r in wide[1:] for cell in r[2:] if cell)

    bids = api.get(f"/api/v1/experiments/{experiment_id}/export", params={"format": "bids"})
    with zipfile.ZipFile(io.BytesIO(bids.content)) as z:
        for member in z.namelist():
            if member.endswith(".tsv"):
                for row in _csv_rows(z.read(member).decode(), "\t"):
                    assert all(spreadsheet_safe(cell) == cell for cell in row), (member, row)


# -- numbers outside any physical range ---------------------------------------------------


@pytest.mark.parametrize(
    "profile, field, rule",
    [
        ({"force_gain_n_per_v": 10**400}, "rig_profile.force_gain_n_per_v", "finite"),
        ({"command_limit_v": 1e308}, "rig_profile.command_limit_v", "between 0.001 and 100"),
        ({"metres_per_count": 5e-324}, "rig_profile.metres_per_count", "between 1e-10 and 0.01"),
        ({"velocity_v_per_mps": True}, "rig_profile.velocity_v_per_mps", "must be a number"),
        ({"force_offset_v": "0.1"}, "rig_profile.force_offset_v", "must be a number"),
        ({"force_offset_v": -1e6}, "rig_profile.force_offset_v", "between 0 and 100"),
        ({"tare_samples": 10**400}, "rig_profile.tare_samples", "0..100000"),
        ({"name": "rig" * 2000}, "rig_profile.name", "at most 100"),
        ({"name": "rig\n2"}, "rig_profile.name", "control characters"),
    ],
)
def test_rig_profile_numbers_have_physical_ranges(api, profile, field, rule):
    s = make_session(api)
    r = api.patch(f"/api/v1/experiments/{s['experiment_id']}", json={"rig_profile": profile})
    assert r.status_code == 422, (r.status_code, r.text[:300])
    assert r.json()["errors"][0]["field"] == field and rule in r.json()["detail"], r.json()


@pytest.mark.parametrize(
    "change, needle",
    [
        ({"mass_conditions": [{"kind": "constant", "m1": 5e-324, "m2": 0.03}]}, "m1 must be >= 0.001"),
        ({"trial_duration_s": 1e-300}, "trial_duration_s must be >= 0.1"),
        ({"rig": {"dt": 1e-9}}, "rig.dt must be >= 1e-05"),
        ({"rig": {"servo_tau": 1e-200}}, "rig.servo_tau must be >= 0.0001"),
        ({"order": {"method": "random", "max_run_same_size": 10**400}}, "max_run_same_size must be <= 2000"),
        ({"box_sizes": [{"name": "b", "length_cm": 1e-30, "width_cm": 1, "height_cm": 1}]}, ">= 0.1"),
    ],
)
def test_protocol_numbers_have_physical_ranges(api, database, change, needle):
    before = _counts(database)
    r = api.post("/api/v1/experiments", json={"name": "E", "protocol": {**small_protocol(), **change}})
    _assert_error(r, 422, needle)
    assert _counts(database) == before
