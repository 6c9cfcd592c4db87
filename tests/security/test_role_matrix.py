"""The role matrix: every route × every kind of caller → its expected status.

The routes come from the app's own route table (``app.routes``), so a route added
without an entry in ``MATRIX`` fails ``test_every_route_has_an_entry``. The callers:
anonymous, the tablet paired with session A, the tablet paired with session B, an
experimenter and an admin by login cookie (with their CSRF token on writes), and an
experimenter's API token. Expected outcomes are exact where the answer is about who
is calling (401, 403, a 303 to the login page), and ``OK`` ("got past authorisation":
any status below 500 that is not 401/403 or a login redirect) where the route lets the
caller in and the rest depends on the body or state.

Elsewhere, not repeated here: pairing tokens and codes single-use and expiring
(tests/tablet/test_pairing.py), unknown users paying for a dummy hash so they take as
long as known ones (tests/accounts/test_login.py::test_unknown_user_is_401_and_pays_for_a_hash),
password length 8-64 (tests/accounts/test_users.py).
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass

import pytest
from fastapi.routing import iter_route_contexts
from fastapi.testclient import TestClient

from app.accounts import service as accounts
from app.main import create_app
from tests.sessions.helpers import current, make_session, run, small_protocol

OK = "ok"
ANY = "any"  # the body decides, whoever calls (a login form, a pairing code): anything but a 5xx
LOGIN = "login"  # 303 to /login?next=...
PAIR = "pair"  # 303 to /pair (the tablet page without a paired tablet)
CALLERS = ("anonymous", "tablet_a", "tablet_b", "experimenter", "admin", "api_token")
PASSWORD = {"exp": "experimenter-password-1", "adm": "administrator-password-1"}

# Rows by kind; each maps a caller to the expected outcome.
PUBLIC = dict.fromkeys(CALLERS, OK)
BODY_DECIDES = dict.fromkeys(CALLERS, ANY)
USER_API = {"anonymous": 401, "tablet_a": 403, "tablet_b": 403, "experimenter": OK, "admin": OK, "api_token": OK}
ADMIN_API = {**USER_API, "experimenter": 403, "api_token": 403}
ANY_API = {**USER_API, "tablet_a": OK, "tablet_b": OK}  # any signed-in caller, a tablet included
TABLET_API = {"anonymous": 401, "tablet_a": OK, "tablet_b": OK, "experimenter": 401, "admin": 401, "api_token": 401}
USER_PAGE = {"anonymous": LOGIN, "tablet_a": 403, "tablet_b": 403, "experimenter": OK, "admin": OK, "api_token": OK}
TABLET_PAGE = {**dict.fromkeys(CALLERS, PAIR), "tablet_a": OK, "tablet_b": OK}
# a page of the report router, guarded like the JSON API: anonymous gets 401, not the login page
USER_PAGE_401 = {**USER_PAGE, "anonymous": 401}

MATRIX: dict[tuple[str, str], dict[str, object]] = {
    ("GET", "/openapi.json"): PUBLIC,
    ("GET", "/healthz"): PUBLIC,
    ("GET", "/static"): PUBLIC,
    # accounts
    ("POST", "/api/v1/auth/login"): BODY_DECIDES,  # 401/422/429
    # a tablet has no login session to end: its device cookie is not a login cookie (403 CSRF)
    ("POST", "/api/v1/auth/logout"): {**ANY_API, "tablet_a": 403, "tablet_b": 403},
    ("GET", "/api/v1/auth/me"): ANY_API,
    ("GET", "/api/v1/tokens"): USER_API,
    ("POST", "/api/v1/tokens"): USER_API,
    ("DELETE", "/api/v1/tokens/{token_id}"): USER_API,
    ("GET", "/api/v1/users"): ADMIN_API,
    ("POST", "/api/v1/users"): ADMIN_API,
    ("GET", "/login"): PUBLIC,
    ("POST", "/login"): BODY_DECIDES,
    # signed out (or never signed in): back to the login page; a tablet cannot sign a user out
    ("POST", "/logout"): {**dict.fromkeys(CALLERS, LOGIN), "tablet_a": 403, "tablet_b": 403},
    # experiments, subjects, sessions, trials: experimenters only
    ("GET", "/api/v1/presets"): USER_API,
    ("GET", "/api/v1/experiments"): USER_API,
    ("POST", "/api/v1/experiments"): USER_API,
    ("GET", "/api/v1/experiments/{experiment_id}"): USER_API,
    ("PATCH", "/api/v1/experiments/{experiment_id}"): USER_API,
    ("DELETE", "/api/v1/experiments/{experiment_id}"): USER_API,
    ("GET", "/api/v1/experiments/{experiment_id}/protocol"): USER_API,
    ("POST", "/api/v1/protocols/validate"): USER_API,
    ("GET", "/api/v1/subjects"): USER_API,
    ("POST", "/api/v1/subjects"): USER_API,
    ("GET", "/api/v1/subjects/{subject_id}"): USER_API,
    ("PATCH", "/api/v1/subjects/{subject_id}"): USER_API,
    ("GET", "/api/v1/experiments/{experiment_id}/sessions"): USER_API,
    ("POST", "/api/v1/experiments/{experiment_id}/sessions"): USER_API,
    ("GET", "/api/v1/sessions/{session_id}"): USER_API,
    ("POST", "/api/v1/sessions/{session_id}/abandon"): USER_API,
    ("POST", "/api/v1/sessions/{session_id}/pause"): USER_API,
    ("POST", "/api/v1/sessions/{session_id}/resume"): USER_API,
    ("GET", "/api/v1/trials/{trial_id}"): USER_API,
    ("POST", "/api/v1/trials/{trial_id}/run"): USER_API,
    ("POST", "/api/v1/trials/{trial_id}/rerun"): USER_API,
    ("POST", "/api/v1/trials/{trial_id}/responses"): USER_API,
    # the tablet
    ("POST", "/api/v1/sessions/{session_id}/pairing"): USER_API,
    ("GET", "/api/v1/sessions/{session_id}/tablet"): USER_API,
    ("GET", "/tablet/api/state"): TABLET_API,
    ("POST", "/tablet/api/answers"): TABLET_API,
    ("POST", "/tablet/api/undo"): TABLET_API,
    ("GET", "/pair"): PUBLIC,
    ("POST", "/pair"): BODY_DECIDES,  # a wrong code: 401
    ("GET", "/pair/{token}"): BODY_DECIDES,  # an unknown token: 401
    ("GET", "/tablet"): TABLET_PAGE,
    ("POST", "/sessions/{session_id}/pairing"): USER_PAGE,
    ("GET", "/sessions/{session_id}/pairing/qr.svg"): USER_PAGE_401,
    ("GET", "/sessions/{session_id}/pairing/{pairing_id}"): USER_PAGE,
    # exports, analysis, report
    ("GET", "/api/v1/experiments/{experiment_id}/export"): USER_API,
    ("GET", "/api/v1/experiments/{experiment_id}/analysis"): USER_API,
    ("GET", "/experiments/{experiment_id}/report"): USER_PAGE_401,
    # the dashboard (pages)
    ("GET", "/"): USER_PAGE,
    ("GET", "/experiments/new"): USER_PAGE,
    ("POST", "/experiments/new"): USER_PAGE,
    ("GET", "/experiments/{experiment_id}"): USER_PAGE,
    ("POST", "/experiments/{experiment_id}/sessions"): USER_PAGE,
    ("POST", "/experiments/{experiment_id}/dry-run"): USER_PAGE,
    ("GET", "/subjects"): USER_PAGE,
    ("POST", "/subjects"): USER_PAGE,
    ("GET", "/subjects/{subject_id}"): USER_PAGE,
    ("POST", "/subjects/{subject_id}"): USER_PAGE,
    ("GET", "/sessions/{session_id}"): USER_PAGE,
    ("POST", "/sessions/{session_id}/trials/{trial_id}/run"): USER_PAGE,
    ("POST", "/sessions/{session_id}/trials/{trial_id}/rerun"): USER_PAGE,
    ("POST", "/sessions/{session_id}/pause"): USER_PAGE,
    ("POST", "/sessions/{session_id}/resume"): USER_PAGE,
    ("POST", "/sessions/{session_id}/abandon"): USER_PAGE,
    ("POST", "/sessions/{session_id}/dry-run"): USER_PAGE,
    ("GET", "/sessions/{session_id}/trials/{trial_id}/trace"): USER_PAGE,
}

# Page routes whose error path is a 500 today (see test_a_page_error_renders_its_error_page):
# authorisation is still checked (a 500 counts as "let in"), the 500 itself is that bug.
KNOWN_PAGE_500 = {
    ("POST", "/sessions/{session_id}/abandon"),
    ("POST", "/sessions/{session_id}/dry-run"),
    ("GET", "/sessions/{session_id}/pairing/{pairing_id}"),
    ("POST", "/sessions/{session_id}/pause"),
    ("POST", "/sessions/{session_id}/resume"),
    ("POST", "/sessions/{session_id}/trials/{trial_id}/rerun"),
    ("POST", "/sessions/{session_id}/trials/{trial_id}/run"),
}

# Routes that end the caller's own credentials: the caller is signed in again afterwards.
ENDS_CREDENTIALS = {("POST", "/api/v1/auth/logout"), ("POST", "/logout")}


def app_routes(app) -> list[tuple[str, str]]:
    """(method, path) of every route the app serves (HEAD is GET's; a mount is its GET)."""
    out = set()
    for route in iter_route_contexts(app.routes):
        methods = route.methods or {"GET"}
        for method in methods - {"HEAD"}:
            out.add((method, route.path))
    return sorted(out, key=lambda mp: (mp[1], mp[0]))


@dataclass
class World:
    app: object
    clients: dict[str, TestClient]
    csrf: dict[str, str]
    ids: dict[str, object]
    spare_token_id: int


def _login(app, username: str, password: str) -> tuple[TestClient, str]:
    c = TestClient(app, raise_server_exceptions=False)
    r = c.post("/api/v1/auth/login", json={"username": username, "password": password})
    assert r.status_code == 200, r.text
    return c, r.json()["csrf_token"]


def _pair(app, api: TestClient, session_id: int) -> tuple[TestClient, str]:
    offer = api.post(f"/api/v1/sessions/{session_id}/pairing")
    assert offer.status_code == 201, offer.text
    tablet = TestClient(app, raise_server_exceptions=False)
    r = tablet.get(offer.json()["url"].replace("http://testserver", ""), follow_redirects=False)
    assert r.status_code == 303, r.text
    page = tablet.get("/tablet")
    return tablet, re.search(r'<meta name="tablet-csrf" content="([0-9a-f]+)">', page.text).group(1)


@pytest.fixture
def world(settings, database):
    # The matrix sends empty login forms from one address: lift the per-IP limit here
    # (test_login_failures_are_rate_limited checks it with the default).
    app = create_app(settings.model_copy(update={"login_max_failures": 10_000}), database=database)
    with database.unit_of_work() as s:
        accounts.create_user(s, "exp", PASSWORD["exp"], "experimenter", actor="test")
        accounts.create_user(s, "adm", PASSWORD["adm"], "admin", actor="test")
        _t, token = accounts.create_api_token(s, "exp", name="matrix", actor="test")
        spare, _plain = accounts.create_api_token(s, "exp", name="spare", actor="test")
        spare_id = spare.id
    with TestClient(app, raise_server_exceptions=False) as api:  # runs the lifespan (trial runner) for the whole test
        api.headers["Authorization"] = f"Bearer {token}"
        a = make_session(api, protocol=small_protocol(), code="A01", name="A")
        _, ta = current(api, a["id"])
        run(api, ta["id"])
        b_subject = api.post("/api/v1/subjects", json={"code": "B01"}).json()
        b = api.post(f"/api/v1/experiments/{a['experiment_id']}/sessions", json={"subject_id": b_subject["id"]}).json()
        _, tb = current(api, b["id"])
        run(api, tb["id"])
        # C: the session the matrix acts on (abandon, pause, ...), so A and B stay open for their tablets
        c_subject = api.post("/api/v1/subjects", json={"code": "C01"}).json()
        c = api.post(f"/api/v1/experiments/{a['experiment_id']}/sessions", json={"subject_id": c_subject["id"]}).json()
        spare_experiment = api.post("/api/v1/experiments", json={"name": "spare", "preset": "rahman2011-exp1"}).json()
        clients = {"anonymous": TestClient(app, raise_server_exceptions=False), "api_token": api}
        csrf = {}
        clients["experimenter"], csrf["experimenter"] = _login(app, "exp", PASSWORD["exp"])
        clients["admin"], csrf["admin"] = _login(app, "adm", PASSWORD["adm"])
        clients["tablet_a"], csrf["tablet_a"] = _pair(app, api, a["id"])
        clients["tablet_b"], csrf["tablet_b"] = _pair(app, api, b["id"])
        ids = {
            "experiment_id": a["experiment_id"],
            "subject_id": c_subject["id"],
            "session_id": c["id"],
            "trial_id": c["trials"][0]["id"],
            "token_id": spare_id,
            "pairing_id": 1,
            "token": "no-such-token",
            "a": a,
            "b": b,
            "trial_a": ta["id"],
            "trial_b": tb["id"],
            "spare_experiment": spare_experiment["id"],
        }
        yield World(app, clients, csrf, ids, spare_id)


def _url(path: str, ids: dict) -> str:
    def sub(m):
        return str(ids[m.group(1)])

    url = re.sub(r"\{(\w+)\}", sub, path)
    if path == "/static":
        url = "/static/css/app.css"
    return url


def call(world: World, caller: str, method: str, path: str, *, csrf: bool = True):
    client = world.clients[caller]
    headers = {}
    if csrf and method != "GET" and caller in world.csrf:
        headers["X-CSRF-Token"] = world.csrf[caller]
    if method != "GET":
        headers["Idempotency-Key"] = f"matrix-{caller}-{method}-{path}"[:200].replace(" ", "_")
    url = _url(path, world.ids)
    kwargs = {"headers": headers, "follow_redirects": False}
    if method in ("POST", "PATCH", "PUT"):
        kwargs["json"] = {}
    if path == "/api/v1/protocols/validate":
        kwargs.pop("json")
        kwargs["files"] = {"file": ("p.json", b"{}", "application/json")}
    return client.request(method, url, **kwargs)


def outcome(r) -> object:
    if r.status_code == 303 and r.headers.get("location", "").startswith("/login"):
        return LOGIN
    if r.status_code == 303 and r.headers.get("location", "").startswith("/pair"):
        return PAIR
    if r.status_code in (401, 403):
        return r.status_code
    return OK


def relogin(world: World, caller: str) -> None:
    if caller in ("experimenter", "admin"):
        user = "exp" if caller == "experimenter" else "adm"
        world.clients[caller], world.csrf[caller] = _login(world.app, user, PASSWORD[user])


def test_every_route_has_an_entry(world):
    routes = set(app_routes(world.app))
    missing = sorted(routes - set(MATRIX))
    stale = sorted(set(MATRIX) - routes)
    assert not missing, f"routes without a role-matrix entry (add them to MATRIX): {missing}"
    assert not stale, f"MATRIX entries for routes that no longer exist: {stale}"


def test_role_matrix(world):
    wrong, errors = [], []
    for method, path in app_routes(world.app):
        expected = MATRIX.get((method, path))
        if expected is None:
            continue  # test_every_route_has_an_entry names it
        for caller in CALLERS:
            r = call(world, caller, method, path)
            if r.status_code >= 500 and (method, path) not in KNOWN_PAGE_500:
                errors.append(f"{method} {path} as {caller}: {r.status_code}")
            got = ANY if expected[caller] == ANY and r.status_code < 500 else outcome(r)
            if got != expected[caller]:
                wrong.append(
                    f"{method} {path} as {caller}: expected {expected[caller]}, got {got} "
                    f"({r.status_code} {r.text[:120]!r})"
                )
            if (method, path) in ENDS_CREDENTIALS:
                relogin(world, caller)
    assert not errors, "\n".join(errors)
    assert not wrong, "\n".join(wrong)
    assert len(app_routes(world.app)) * len(CALLERS) >= 400  # the whole table was walked


def test_cookie_writes_without_the_csrf_token_are_refused(world):
    """Every write a cookie lets in, sent without the CSRF token: 403, for users and tablets."""
    let_in = []
    for method, path in app_routes(world.app):
        if method == "GET" or (method, path) not in MATRIX:
            continue
        for caller in ("experimenter", "tablet_a"):
            if MATRIX[(method, path)][caller] != OK or MATRIX[(method, path)] is PUBLIC:
                continue
            r = call(world, caller, method, path, csrf=False)
            if r.status_code != 403:
                let_in.append(f"{method} {path} as {caller} without CSRF: {r.status_code} {r.text[:100]!r}")
            if (method, path) in ENDS_CREDENTIALS:
                relogin(world, caller)
    assert not let_in, "\n".join(let_in)


def test_a_page_error_renders_its_error_page(world):
    client = world.clients["experimenter"]
    r = client.post(
        f"/sessions/{world.ids['session_id']}/pause",
        data={"csrf_token": world.csrf["experimenter"]},
        follow_redirects=False,
    )
    assert r.status_code == 409, (r.status_code, r.text[:200])
    assert "text/html" in r.headers["content-type"]


# -- a tablet sees and answers its own session only --------------------------------------------


def test_a_tablet_cannot_answer_or_undo_another_sessions_trial(world, database):
    from sqlalchemy import func, select

    from app.responses.models import Response

    def n_responses():
        with database.unit_of_work(write=False) as s:
            return s.scalar(select(func.count()).select_from(Response))

    a_trial, b_trial = world.ids["trial_a"], world.ids["trial_b"]
    tablet_a, tablet_b = world.clients["tablet_a"], world.clients["tablet_b"]
    state = tablet_a.get("/tablet/api/state").json()
    assert state["trial"]["id"] == a_trial
    assert tablet_b.get("/tablet/api/state").json()["trial"]["id"] == b_trial
    ok = tablet_a.post(
        "/tablet/api/answers",
        json={"trial_id": a_trial, "kind": "maneuverability", "value": 1},
        headers={"Idempotency-Key": "a-1", "X-CSRF-Token": world.csrf["tablet_a"]},
    )
    assert ok.status_code == 201, ok.text
    before = n_responses()
    r = tablet_b.post(
        "/tablet/api/answers",
        json={"trial_id": a_trial, "kind": "maneuverability", "value": 2},
        headers={"Idempotency-Key": "b-1", "X-CSRF-Token": world.csrf["tablet_b"]},
    )
    assert r.status_code in (403, 404, 409), r.text
    r = tablet_b.post(
        "/tablet/api/undo", json={"trial_id": a_trial, "key": "a-1"}, headers={"X-CSRF-Token": world.csrf["tablet_b"]}
    )
    assert r.status_code in (403, 404, 409), r.text
    # tablet B's CSRF token is not tablet A's
    r = tablet_a.post(
        "/tablet/api/answers",
        json={"trial_id": a_trial, "kind": "maneuverability", "value": 1},
        headers={"Idempotency-Key": "a-2", "X-CSRF-Token": world.csrf["tablet_b"]},
    )
    assert r.status_code == 403
    assert n_responses() == before


# -- cookies, CSRF, rate limit, headers, logs -----------------------------------------------------


def _flags(set_cookie: str) -> set[str]:
    return {p.strip().lower() for p in set_cookie.split(";")[1:]}


def test_session_and_device_cookies_are_httponly_and_samesite(world):
    c = TestClient(world.app)
    r = c.post("/api/v1/auth/login", json={"username": "exp", "password": PASSWORD["exp"]})
    cookies = {h.split("=", 1)[0]: h for h in r.headers.get_list("set-cookie")}
    from app.accounts.security import SESSION_COOKIE
    from app.tablet.security import DEVICE_COOKIE

    assert {"httponly", "samesite=lax"} <= _flags(cookies[SESSION_COOKIE])
    csrf_cookie = cookies["assistlab_csrf"]
    assert "httponly" not in _flags(csrf_cookie) and "samesite=lax" in _flags(csrf_cookie)  # read by the page
    world.clients["experimenter"], world.csrf["experimenter"] = c, r.json()["csrf_token"]
    offer = world.clients["api_token"].post(f"/api/v1/sessions/{world.ids['b']['id']}/pairing").json()
    paired = TestClient(world.app).get(offer["url"].replace("http://testserver", ""), follow_redirects=False)
    device = [h for h in paired.headers.get_list("set-cookie") if h.startswith(DEVICE_COOKIE + "=")][0]
    assert {"httponly", "samesite=lax"} <= _flags(device)


def test_login_failures_are_rate_limited(settings, database):
    app = create_app(settings, database=database)  # the default limit
    with database.unit_of_work() as s:
        accounts.create_user(s, "victim", "victim-password-1", "experimenter", actor="test")
    with TestClient(app) as c:
        codes = [
            c.post("/api/v1/auth/login", json={"username": "victim", "password": "wrong-password"}).status_code
            for _ in range(settings.login_max_failures + 1)
        ]
        assert codes[:-1] == [401] * settings.login_max_failures and codes[-1] == 429
        # the right password does not get through the limit either
        r = c.post("/api/v1/auth/login", json={"username": "victim", "password": "victim-password-1"})
        assert r.status_code == 429 and int(r.headers["retry-after"]) > 0


def test_security_headers_on_every_kind_of_response(world, settings):
    checks = [
        world.clients["anonymous"].get("/healthz"),  # JSON
        world.clients["anonymous"].get("/api/v1/experiments"),  # 401
        world.clients["api_token"].get("/api/v1/experiments/999999"),  # 404
        world.clients["experimenter"].get("/"),  # an HTML page
        world.clients["anonymous"].get("/login"),
        world.clients["tablet_a"].get("/tablet"),
        world.clients["anonymous"].get("/static/css/app.css"),
        world.clients["api_token"].post(
            "/api/v1/subjects",
            content=b"x" * (settings.max_body_bytes + 1),
            headers={"content-type": "application/json"},
        ),  # 413
    ]
    missing = []
    for r in checks:
        h = r.headers
        csp = h.get("content-security-policy", "")
        script_src = next((d for d in csp.split(";") if d.strip().startswith("script-src")), "")
        ok = (
            "frame-ancestors 'none'" in csp
            and "'unsafe-inline'" not in script_src
            and script_src
            and h.get("x-content-type-options") == "nosniff"
            and h.get("referrer-policy")
        )
        if not ok:
            missing.append(f"{r.request.method} {r.request.url.path} {r.status_code}: {dict(h)}")
    assert not missing, "\n".join(missing)


def test_no_password_or_token_in_any_log_line(world, caplog):
    caplog.set_level(logging.DEBUG)
    anonymous, api = world.clients["anonymous"], world.clients["api_token"]
    secret_password = "a-Secret-passw0rd-to-find"
    created = TestClient(world.app)
    created.post("/api/v1/auth/login", json={"username": "adm", "password": PASSWORD["adm"]})
    admin_csrf = created.cookies.get("assistlab_csrf")
    r = created.post(
        "/api/v1/users",
        json={"username": "newbie", "password": secret_password, "role": "experimenter"},
        headers={"X-CSRF-Token": admin_csrf},
    )
    assert r.status_code == 201, r.text
    login = anonymous.post("/api/v1/auth/login", json={"username": "newbie", "password": secret_password})
    assert login.status_code == 200
    session_cookie = login.cookies.get("assistlab_session") or ""
    token = anonymous.post(
        "/api/v1/tokens", json={"name": "script"}, headers={"X-CSRF-Token": login.json()["csrf_token"]}
    ).json()["token"]
    failed = anonymous.post("/api/v1/auth/login", json={"username": "newbie", "password": secret_password + "x"})
    assert failed.status_code == 401
    unknown = anonymous.post("/api/v1/auth/login", json={"username": "nobody", "password": secret_password})
    assert unknown.status_code == 401
    offer = api.post(f"/api/v1/sessions/{world.ids['a']['id']}/pairing").json()
    bad_bearer = anonymous.get("/api/v1/auth/me", headers={"Authorization": f"Bearer {token}x"})
    assert bad_bearer.status_code == 401
    secrets_ = [secret_password, PASSWORD["adm"], token, offer["code"], offer["url"].rsplit("/", 1)[1]]
    if session_cookie:
        secrets_.append(session_cookie)
    lines = [record.getMessage() + " " + str(record.args) + " " + (record.exc_text or "") for record in caplog.records]
    leaks = [(s, line) for s in secrets_ for line in lines if s in line]
    assert not leaks, leaks
