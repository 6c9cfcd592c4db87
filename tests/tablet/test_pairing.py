"""Pairing: one-time tokens and codes, stored hashed, expiring; the device cookie; the tablet's status."""

from __future__ import annotations

import datetime as dt
import hashlib

from fastapi.testclient import TestClient
from sqlalchemy import select, update

from app.db import utcnow
from app.tablet import security
from app.tablet.models import PairingToken, TabletDevice
from tests.sessions.helpers import make_session
from tests.tablet.helpers import Tablet, offer, paired_tablet


def _sha(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def test_offer_has_code_url_expiry_and_is_stored_hashed(api, database):
    s = make_session(api)
    body = offer(api, s["id"])
    assert len(body["code"]) == 6 and set(body["code"]) <= set(security.CODE_ALPHABET)
    assert not set(body["code"]) & set("0O1I")
    assert body["url"].startswith("http://testserver/pair#")
    token = body["url"].partition("#")[2]
    expires = dt.datetime.fromisoformat(body["expires_at"])
    assert dt.timedelta(minutes=9) < expires - utcnow() <= dt.timedelta(minutes=10)
    with database.unit_of_work(write=False) as db:
        row = db.scalars(select(PairingToken)).one()
        assert row.session_id == s["id"] and row.used_at is None
        assert row.token_hash == _sha(token) and row.code_hash == _sha(body["code"])
        stored = " ".join(str(v) for v in row.__dict__.values())
    assert token not in stored and body["code"] not in stored


def test_url_pairs_the_browser_with_an_httponly_lax_cookie(app, api, database):
    s = make_session(api)
    tablet = Tablet(app)
    r = tablet.pair_with_url(offer(api, s["id"])["url"])
    assert r.status_code == 303 and r.headers["location"] == "/tablet"
    cookie = r.headers["set-cookie"]
    assert cookie.startswith(f"{security.DEVICE_COOKIE}=")
    flags = [p.strip().lower() for p in cookie.split(";")]
    assert "httponly" in flags and "samesite=lax" in flags and "path=/" in flags and "secure" not in flags
    device_token = cookie.split(";")[0].split("=", 1)[1]
    with database.unit_of_work(write=False) as db:
        device = db.scalars(select(TabletDevice)).one()
        assert device.session_id == s["id"] and device.token_hash == _sha(device_token)
        assert device.user_agent == "testclient" and device.revoked_at is None


def test_cookie_is_secure_over_https(app, api):
    s = make_session(api)
    token = offer(api, s["id"])["url"].partition("#")[2]
    r = TestClient(app, base_url="https://testserver").post("/pair", data={"token": token}, follow_redirects=False)
    assert r.status_code == 303 and "secure" in [p.strip().lower() for p in r.headers["set-cookie"].split(";")]


def test_code_pairs_typed_in_any_case_with_separators(app, api):
    s = make_session(api)
    code = offer(api, s["id"])["code"]
    tablet = Tablet(app)
    r = tablet.pair_with_code(f" {code[:3].lower()}-{code[3:]} ")
    assert r.status_code == 303 and r.headers["location"] == "/tablet"
    assert tablet.state()["screen"] == "waiting"


def test_token_and_code_are_single_use(app, api):
    s = make_session(api)
    body = offer(api, s["id"])
    assert Tablet(app).pair_with_url(body["url"]).status_code == 303
    again = Tablet(app).pair_with_url(body["url"])
    assert again.status_code == 401 and "expired or was already used" in again.text
    assert "set-cookie" not in again.headers
    # The code belongs to the same offer: spent with it.
    assert Tablet(app).pair_with_code(body["code"]).status_code == 401


def test_expired_offer_is_refused(app, api, database):
    s = make_session(api)
    body = offer(api, s["id"])
    with database.unit_of_work() as db:
        db.execute(update(PairingToken).values(expires_at=utcnow() - dt.timedelta(seconds=1)))
    assert Tablet(app).pair_with_url(body["url"]).status_code == 401
    assert Tablet(app).pair_with_code(body["code"]).status_code == 401


def test_unknown_token_and_code_are_refused(app, api):
    make_session(api)
    tablet = Tablet(app)
    assert tablet.pair_with_url("/pair#not-a-token").status_code == 401
    r = tablet.pair_with_code("ABCDEF")
    assert r.status_code == 401 and "did not work" in r.text
    assert tablet.client.get("/tablet", follow_redirects=False).headers["location"] == "/pair"


def test_wrong_codes_are_rate_limited_per_client(app, api, settings):
    s = make_session(api)
    code = offer(api, s["id"])["code"]
    tablet = Tablet(app)
    for _ in range(settings.pairing_max_failures):
        assert tablet.pair_with_code("ZZZZZZ").status_code == 401
    # Now even the right code waits: guessing cannot go on.
    assert tablet.pair_with_code(code).status_code == 429


def test_offer_only_for_open_sessions(api):
    s = make_session(api)
    api.post(f"/api/v1/sessions/{s['id']}/abandon", json={"reason": "test"})
    r = api.post(f"/api/v1/sessions/{s['id']}/pairing")
    assert r.status_code == 409
    assert api.post("/api/v1/sessions/999/pairing").status_code == 404


def test_pairing_again_revokes_the_earlier_tablet(app, api):
    s = make_session(api)
    first = paired_tablet(app, api, s["id"])
    second = paired_tablet(app, api, s["id"])
    assert first.client.get("/tablet/api/state").status_code == 401
    assert second.state()["screen"] == "waiting"


def test_tablet_status_paired_online_last_seen(app, api, database):
    s = make_session(api)
    url = f"/api/v1/sessions/{s['id']}/tablet"
    assert api.get(url).json() == {"paired": False, "online": False, "last_seen_at": None}
    tablet = paired_tablet(app, api, s["id"])
    status = api.get(url).json()
    assert status["paired"] and status["online"]
    # Polls stamp last_seen_at at most every DEVICE_TOUCH_INTERVAL: a burst writes nothing.
    old = utcnow() - dt.timedelta(minutes=5)
    with database.unit_of_work() as db:
        db.execute(update(TabletDevice).values(last_seen_at=old))
    assert api.get(url).json()["online"] is False
    tablet.state()
    first = api.get(url).json()["last_seen_at"]
    assert first is not None and dt.datetime.fromisoformat(first) > old
    tablet.state()
    assert api.get(url).json()["last_seen_at"] == first
    assert api.get(url).json()["online"] is True


def test_qr_code_is_inline_and_no_request_line_carries_the_token(app, api):
    import base64

    s = make_session(api)
    body = offer(api, s["id"])
    token = body["url"].partition("#")[2]
    assert token and token not in body["url"].partition("#")[0]  # only in the fragment, never sent
    assert "qr_svg_url" not in body and body["qr_svg"].startswith("data:image/svg+xml;base64,")
    svg = base64.b64decode(body["qr_svg"].split(",", 1)[1]).decode()
    assert "<svg" in svg and "<script" not in svg
    # the old routes that carried the token in the path or query are gone
    assert api.get(f"/sessions/{s['id']}/pairing/qr.svg?token={token}").status_code in (404, 422)
    assert api.get(f"/pair/{token}", follow_redirects=False).status_code == 404


def test_opening_the_link_spends_nothing_only_the_confirm_button_pairs(app, api, database):
    """A chat app's link preview (a GET, without the fragment) used to spend the offer."""
    s = make_session(api)
    url = offer(api, s["id"])["url"]
    preview = TestClient(app)
    for _ in range(3):
        page = preview.get(url.replace("http://testserver", ""))  # httpx, like browsers, drops the fragment
        assert page.status_code == 200 and 'id="pair-link-form"' in page.text and "pair.js" in page.text
    with database.unit_of_work(write=False) as db:
        assert db.scalars(select(PairingToken)).one().used_at is None
    assert Tablet(app).pair_with_url(url).status_code == 303


def test_wrong_codes_are_rate_limited_for_all_clients_together(app, api, settings):
    from app.main import create_app

    limited = create_app(settings.model_copy(update={"pairing_max_failures_global": 4}), database=app.state.database)
    s = make_session(api)
    code = offer(api, s["id"])["code"]
    with TestClient(limited) as _lifespan:
        for n in range(4):  # four addresses, one wrong code each: under each address's own limit
            r = TestClient(limited, client=(f"198.51.100.{n}", 1000)).post("/pair", data={"code": "ZZZZZZ"})
            assert r.status_code == 401
        r = TestClient(limited, client=("198.51.100.99", 1000)).post("/pair", data={"code": code})
        assert r.status_code == 429
        # the link still pairs: its token cannot be guessed, and wrong codes must not block it
        link = offer(api, s["id"])["url"].partition("#")[2]
        r = TestClient(limited, client=("198.51.100.99", 1000)).post(
            "/pair", data={"token": link}, follow_redirects=False
        )
        assert r.status_code == 303


def test_pairing_panel_for_the_session_runner(client, database):
    """The HTML panel the dashboard swaps in: cookie session + CSRF, code, QR image, no script."""
    from tests.conftest import make_user

    make_user(database, "bob", password="correct horse battery")
    login = client.post("/api/v1/auth/login", json={"username": "bob", "password": "correct horse battery"})
    csrf = login.json()["csrf_token"]
    token = make_user(database, "carol")
    client.headers["Authorization"] = f"Bearer {token}"
    s = make_session(client)
    members = f"/api/v1/experiments/{s['experiment_id']}/members"
    assert client.post(members, json={"username": "bob", "role": "experimenter"}).status_code == 201
    del client.headers["Authorization"]
    assert client.post(f"/sessions/{s['id']}/pairing").status_code == 403  # no CSRF token
    r = client.post(f"/sessions/{s['id']}/pairing", headers={"X-CSRF-Token": csrf, "HX-Request": "true"})
    assert r.status_code == 200, r.text
    assert 'id="pairing-panel"' in r.text and 'id="pairing-qr"' in r.text and "<html" not in r.text
    assert "<script" not in r.text
    qr = r.text.split('src="', 1)[1].split('"', 1)[0]
    assert qr.startswith("data:image/svg+xml;base64,")  # inline: no request of its own carries the token
    # The panel polls its offer: 204 while open, then it gives way to "paired".
    poll = r.text.split('hx-get="', 1)[1].split('"', 1)[0]
    assert client.get(poll, headers={"HX-Request": "true"}).status_code == 204
    url = r.text.split('<code id="pairing-url">', 1)[1].split("<", 1)[0]
    assert Tablet(client.app).pair_with_url(url).status_code == 303
    settled = client.get(poll, headers={"HX-Request": "true"})
    assert settled.status_code == 200 and "Tablet paired." in settled.text and "Pair another tablet" in settled.text
    # "Tablet paired." asks to go after a few seconds, leaving the button alone.
    again = settled.text.split('hx-get="', 1)[1].split('"', 1)[0]
    assert 'hx-trigger="load delay:4s"' in settled.text and again == poll + "?shown=1"
    cleared = client.get(again, headers={"HX-Request": "true"})
    assert cleared.status_code == 200 and "Tablet paired." not in cleared.text and "Pair another tablet" in cleared.text
    assert client.get(f"/sessions/{s['id']}/pairing/999", headers={"HX-Request": "true"}).status_code == 404
