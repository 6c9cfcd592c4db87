"""The role matrix: every route × every kind of caller → its expected status.

The routes come from the app's own route table (``app.routes``), so a route added
without an entry in ``MATRIX`` fails ``test_every_route_has_an_entry``. The callers:
anonymous, the tablet paired with session A, the tablet paired with session B, an
experimenter (the owner of the experiment the matrix acts on) and an admin by login
cookie (with their CSRF token on writes), the experimenter's API token, another
experimenter who owns an experiment of their own but is no member of this one, and a
viewer of this experiment. Expected outcomes are exact where the answer is about who
is calling (401, 403, a 303 to the login page, and ``HIDDEN``: the 404 a non-member
gets for another's experiment, its sessions and trials), and ``OK`` ("got past
authorisation": any status below 500 that is not 401/403 or a login redirect) where
the route lets the caller in and the rest depends on the body or state.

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
HIDDEN = "hidden"  # 404: not a member, as if the experiment did not exist
CALLERS = ("anonymous", "tablet_a", "tablet_b", "experimenter", "admin", "api_token", "other_experimenter", "viewer")
PASSWORD = {
    "exp": "experimenter-password-1",
    "adm": "administrator-password-1",
    "exp2": "other-experimenter-password-1",
    "view": "viewer-password-1",
}
LOGINS = {"experimenter": "exp", "admin": "adm", "other_experimenter": "exp2", "viewer": "view"}

# Rows by kind; each maps a caller to the expected outcome.
PUBLIC = dict.fromkeys(CALLERS, OK)
BODY_DECIDES = dict.fromkeys(CALLERS, ANY)
USER_API = {
    "anonymous": 401,
    "tablet_a": 403,
    "tablet_b": 403,
    "experimenter": OK,
    "admin": OK,
    "api_token": OK,
    "other_experimenter": OK,
    "viewer": OK,
}
ADMIN_API = {**USER_API, "experimenter": 403, "api_token": 403, "other_experimenter": 403, "viewer": 403}
# what makes credentials or accounts: a person signed in with a password, never a token
SIGNED_IN_API = {**USER_API, "api_token": 403}
SIGNED_IN_ADMIN_API = {**ADMIN_API}
ANY_API = {**USER_API, "tablet_a": OK, "tablet_b": OK}  # any signed-in caller, a tablet included
TABLET_API = {**dict.fromkeys(CALLERS, 401), "tablet_a": OK, "tablet_b": OK}
USER_PAGE = {**USER_API, "anonymous": LOGIN}
TABLET_PAGE = {**dict.fromkeys(CALLERS, PAIR), "tablet_a": OK, "tablet_b": OK}
# a page of the report router, guarded like the JSON API: anonymous gets 401, not the login page
USER_PAGE_401 = {**USER_PAGE, "anonymous": 401}
# The experiment A the matrix acts on (its sessions, trials, exports): members read, the viewer
# cannot write, the other experimenter does not see it at all.
READ_A = {**USER_API, "other_experimenter": HIDDEN}
RUN_A = {**READ_A, "viewer": 403}
OWN_A = RUN_A
READ_A_PAGE = {**READ_A, "anonymous": LOGIN}
RUN_A_PAGE = {**RUN_A, "anonymous": LOGIN}
READ_A_PAGE_401 = {**READ_A_PAGE, "anonymous": 401}
# a subject of experiment A: anyone sees the register; only its experimenters change it
WRITE_SUBJECT_A = {**USER_API, "other_experimenter": 403, "viewer": 403}
WRITE_SUBJECT_A_PAGE = {**WRITE_SUBJECT_A, "anonymous": LOGIN}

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
    ("POST", "/api/v1/tokens"): SIGNED_IN_API,
    ("DELETE", "/api/v1/tokens/{token_id}"): USER_API,
    ("GET", "/api/v1/users"): ADMIN_API,
    ("POST", "/api/v1/users"): SIGNED_IN_ADMIN_API,
    ("PATCH", "/api/v1/users/{user_id}"): SIGNED_IN_ADMIN_API,
    ("POST", "/api/v1/users/{user_id}/password"): SIGNED_IN_ADMIN_API,
    ("POST", "/api/v1/auth/password"): SIGNED_IN_API,
    ("GET", "/api/v1/auth/sessions"): USER_API,
    ("DELETE", "/api/v1/auth/sessions/{login_session_id}"): USER_API,
    ("GET", "/login"): PUBLIC,
    ("POST", "/login"): BODY_DECIDES,
    # signed out (or never signed in): back to the login page; a tablet cannot sign a user out
    ("POST", "/logout"): {**dict.fromkeys(CALLERS, LOGIN), "tablet_a": 403, "tablet_b": 403},
    # experiments, subjects, sessions, trials: experimenters only
    ("GET", "/api/v1/presets"): USER_API,
    ("GET", "/api/v1/experiments"): USER_API,
    ("POST", "/api/v1/experiments"): USER_API,
    ("GET", "/api/v1/experiments/{experiment_id}"): READ_A,
    ("PATCH", "/api/v1/experiments/{experiment_id}"): OWN_A,
    ("DELETE", "/api/v1/experiments/{experiment_id}"): OWN_A,
    ("GET", "/api/v1/experiments/{experiment_id}/members"): READ_A,
    ("POST", "/api/v1/experiments/{experiment_id}/members"): OWN_A,
    ("PATCH", "/api/v1/experiments/{experiment_id}/members/{user_id}"): OWN_A,
    ("DELETE", "/api/v1/experiments/{experiment_id}/members/{user_id}"): OWN_A,
    ("GET", "/api/v1/experiments/{experiment_id}/protocol"): READ_A,
    ("POST", "/api/v1/protocols/validate"): USER_API,
    ("GET", "/api/v1/subjects"): USER_API,
    ("POST", "/api/v1/subjects"): USER_API,
    ("GET", "/api/v1/subjects/{subject_id}"): USER_API,
    ("PATCH", "/api/v1/subjects/{subject_id}"): WRITE_SUBJECT_A,
    ("GET", "/api/v1/experiments/{experiment_id}/sessions"): READ_A,
    ("POST", "/api/v1/experiments/{experiment_id}/sessions"): RUN_A,
    ("GET", "/api/v1/experiments/{experiment_id}/dry-runs"): READ_A,
    ("POST", "/api/v1/experiments/{experiment_id}/dry-runs"): RUN_A,
    ("GET", "/api/v1/sessions/{session_id}"): READ_A,
    ("POST", "/api/v1/sessions/{session_id}/abandon"): RUN_A,
    ("POST", "/api/v1/sessions/{session_id}/pause"): RUN_A,
    ("POST", "/api/v1/sessions/{session_id}/resume"): RUN_A,
    ("GET", "/api/v1/sessions/{session_id}/force-calibrations"): READ_A,
    ("POST", "/api/v1/sessions/{session_id}/force-calibrations"): RUN_A,
    ("GET", "/api/v1/trials/{trial_id}"): READ_A,
    ("POST", "/api/v1/trials/{trial_id}/run"): RUN_A,
    ("POST", "/api/v1/trials/{trial_id}/rerun"): RUN_A,
    ("POST", "/api/v1/trials/{trial_id}/responses"): RUN_A,
    # the tablet
    ("POST", "/api/v1/sessions/{session_id}/pairing"): RUN_A,
    ("GET", "/api/v1/sessions/{session_id}/tablet"): READ_A,
    ("GET", "/tablet/api/state"): TABLET_API,
    ("POST", "/tablet/api/answers"): TABLET_API,
    ("POST", "/tablet/api/undo"): TABLET_API,
    ("GET", "/pair"): PUBLIC,
    ("POST", "/pair"): BODY_DECIDES,  # a wrong code: 401
    ("GET", "/tablet"): TABLET_PAGE,
    ("POST", "/sessions/{session_id}/pairing"): RUN_A_PAGE,
    ("GET", "/sessions/{session_id}/pairing/{pairing_id}"): RUN_A_PAGE,
    # exports, analysis, report
    ("GET", "/api/v1/experiments/{experiment_id}/export"): READ_A,
    ("GET", "/api/v1/experiments/{experiment_id}/analysis"): READ_A,
    # a power analysis: members read it, experimenters start and cancel it
    ("GET", "/api/v1/experiments/{experiment_id}/power"): READ_A,
    ("POST", "/api/v1/experiments/{experiment_id}/power"): RUN_A,
    ("POST", "/api/v1/experiments/{experiment_id}/power/cancel"): RUN_A,
    ("GET", "/experiments/{experiment_id}/report"): READ_A_PAGE_401,
    ("GET", "/experiments/{experiment_id}/power"): READ_A_PAGE,
    ("POST", "/experiments/{experiment_id}/power"): RUN_A_PAGE,
    ("POST", "/experiments/{experiment_id}/power/cancel"): RUN_A_PAGE,
    # the dashboard (pages)
    ("GET", "/"): USER_PAGE,
    ("GET", "/experiments/new"): USER_PAGE,
    ("POST", "/experiments/new"): USER_PAGE,
    ("GET", "/experiments/{experiment_id}"): READ_A_PAGE,
    ("POST", "/experiments/{experiment_id}/members"): RUN_A_PAGE,
    ("POST", "/experiments/{experiment_id}/members/{user_id}/remove"): RUN_A_PAGE,
    ("POST", "/experiments/{experiment_id}/sessions"): RUN_A_PAGE,
    ("POST", "/experiments/{experiment_id}/dry-run"): RUN_A_PAGE,
    ("GET", "/subjects"): USER_PAGE,
    ("POST", "/subjects"): USER_PAGE,
    ("GET", "/subjects/{subject_id}"): USER_PAGE,
    ("POST", "/subjects/{subject_id}"): WRITE_SUBJECT_A_PAGE,
    ("GET", "/sessions/{session_id}"): READ_A_PAGE,
    ("POST", "/sessions/{session_id}/trials/{trial_id}/run"): RUN_A_PAGE,
    ("POST", "/sessions/{session_id}/trials/{trial_id}/rerun"): RUN_A_PAGE,
    ("POST", "/sessions/{session_id}/pause"): RUN_A_PAGE,
    ("POST", "/sessions/{session_id}/resume"): RUN_A_PAGE,
    ("POST", "/sessions/{session_id}/abandon"): RUN_A_PAGE,
    ("POST", "/sessions/{session_id}/dry-run"): RUN_A_PAGE,
    ("POST", "/sessions/{session_id}/force-calibration"): RUN_A_PAGE,
    ("GET", "/sessions/{session_id}/trials/{trial_id}/trace"): READ_A_PAGE,
}

# Routes that end the caller's own credentials: the caller is signed in again afterwards.
ENDS_CREDENTIALS = {
    ("POST", "/api/v1/auth/logout"),
    ("POST", "/logout"),
    ("DELETE", "/api/v1/auth/sessions/{login_session_id}"),
}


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
    token = offer.json()["url"].partition("#")[2]
    r = tablet.post("/pair", data={"token": token}, follow_redirects=False)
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
        accounts.create_user(s, "exp2", PASSWORD["exp2"], "experimenter", actor="test")
        accounts.create_user(s, "view", PASSWORD["view"], "experimenter", actor="test")
        # the member the member routes change and remove (not the viewer, who must stay one)
        spare_member_id = accounts.create_user(s, "spare", "spare-member-password", "experimenter", actor="test").id
        _t, token = accounts.create_api_token(s, "exp", name="matrix", actor="test")
        spare, _plain = accounts.create_api_token(s, "exp", name="spare", actor="test")
        spare_id = spare.id
    with TestClient(app, raise_server_exceptions=False) as api:  # runs the lifespan (trial runner) for the whole test
        api.headers["Authorization"] = f"Bearer {token}"
        a = make_session(api, protocol=small_protocol(), code="A01", name="A")
        _, ta = current(api, a["id"])
        run(api, ta["id"])
        b_subject = api.post("/api/v1/subjects", json={"code": "B01", "consent": {"by": "test"}}).json()
        b = api.post(f"/api/v1/experiments/{a['experiment_id']}/sessions", json={"subject_id": b_subject["id"]}).json()
        _, tb = current(api, b["id"])
        run(api, tb["id"])
        # C: the session the matrix acts on (abandon, pause, ...), so A and B stay open for their tablets
        c_subject = api.post("/api/v1/subjects", json={"code": "C01", "consent": {"by": "test"}}).json()
        c = api.post(f"/api/v1/experiments/{a['experiment_id']}/sessions", json={"subject_id": c_subject["id"]}).json()
        spare_experiment = api.post("/api/v1/experiments", json={"name": "spare", "preset": "rahman2011-exp1"}).json()
        for username in ("view", "spare"):
            r = api.post(
                f"/api/v1/experiments/{a['experiment_id']}/members", json={"username": username, "role": "viewer"}
            )
            assert r.status_code == 201, r.text
        clients = {"anonymous": TestClient(app, raise_server_exceptions=False), "api_token": api}
        csrf = {}
        for caller, user in LOGINS.items():
            clients[caller], csrf[caller] = _login(app, user, PASSWORD[user])
        # the other experimenter owns an experiment of their own, with a session
        own = clients["other_experimenter"].post(
            "/api/v1/experiments",
            json={"name": "B's own", "preset": "rahman2011-exp1"},
            headers={"X-CSRF-Token": csrf["other_experimenter"]},
        )
        assert own.status_code == 201, own.text
        clients["tablet_a"], csrf["tablet_a"] = _pair(app, api, a["id"])
        clients["tablet_b"], csrf["tablet_b"] = _pair(app, api, b["id"])
        ids = {
            "experiment_id": a["experiment_id"],
            "subject_id": c_subject["id"],
            "session_id": c["id"],
            "trial_id": c["trials"][0]["id"],
            "token_id": spare_id,
            "user_id": spare_member_id,
            "login_session_id": 999_999,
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
    if caller in LOGINS:
        user = LOGINS[caller]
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
            if r.status_code >= 500:
                errors.append(f"{method} {path} as {caller}: {r.status_code}")
            if expected[caller] == ANY and r.status_code < 500:
                got = ANY
            elif expected[caller] == HIDDEN and r.status_code == 404:
                got = HIDDEN
            else:
                got = outcome(r)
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
    paired = TestClient(world.app).post("/pair", data={"token": offer["url"].partition("#")[2]}, follow_redirects=False)
    device = [h for h in paired.headers.get_list("set-cookie") if h.startswith(DEVICE_COOKIE + "=")][0]
    assert {"httponly", "samesite=lax"} <= _flags(device)


def test_wrong_passwords_delay_that_username_and_address_but_lock_nobody_out(settings, database):
    """A growing delay per (username, address), not a lockout: five wrong passwords used to
    lock a known username for 15 minutes, the right password from anywhere included."""
    import time

    app = create_app(settings, database=database)  # the default limits
    with database.unit_of_work() as s:
        accounts.create_user(s, "victim", "victim-password-1", "experimenter", actor="test")
    wrong = {"username": "victim", "password": "wrong-password"}
    right = {"username": "victim", "password": "victim-password-1"}
    with TestClient(app, client=("203.0.113.7", 4000)) as attacker, TestClient(app, client=("10.1.2.3", 5000)) as owner:
        codes = [
            attacker.post("/api/v1/auth/login", json=wrong).status_code for _ in range(settings.login_max_failures)
        ]
        assert codes == [401] * settings.login_max_failures
        # the attacker's next try must wait (1 s, then 2, 4, ...), the right password included
        r = attacker.post("/api/v1/auth/login", json=right)
        assert r.status_code == 429 and 1 <= int(r.headers["retry-after"]) <= 2
        # while the victim, from their own address, signs in at once
        assert owner.post("/api/v1/auth/login", json=right).status_code == 200
        time.sleep(1.1)
        assert attacker.post("/api/v1/auth/login", json=wrong).status_code == 401  # allowed again after 1 s ...
        r = attacker.post("/api/v1/auth/login", json=wrong)
        assert r.status_code == 429 and int(r.headers["retry-after"]) == 2  # ... and now it waits twice as long


def test_successful_logins_are_rate_limited_too(settings, database):
    app = create_app(settings.model_copy(update={"login_max_successes_per_minute": 3}), database=database)
    with database.unit_of_work() as s:
        accounts.create_user(s, "busy", "busy-password-1", "experimenter", actor="test")
    with TestClient(app) as c:
        right = {"username": "busy", "password": "busy-password-1"}
        codes = [c.post("/api/v1/auth/login", json=right).status_code for _ in range(4)]
        assert codes == [200, 200, 200, 429]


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
    assert any("/api/v1/auth/login" in line for line in lines)  # the requests' log lines were captured
    assert not leaks, leaks
