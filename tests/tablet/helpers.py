"""Builders for tablet tests: pair a second client with a session and act as its tablet."""

from __future__ import annotations

import re
import uuid

from fastapi.testclient import TestClient

from tests.sessions.helpers import current, make_session, run  # noqa: F401  (re-exported for the tests)


class Tablet:
    """A browser paired with a session: its own cookies, its CSRF token from the tablet page."""

    def __init__(self, app):
        self.client = TestClient(app)
        self.csrf = ""

    def pair_with_url(self, url: str):
        """Open the pairing link and press its confirm button: the token is in the link's
        fragment, which the browser keeps to itself (static/js/pair.js posts it)."""
        path, _, token = url.replace("http://testserver", "").partition("#")
        page = self.client.get(path)
        assert page.status_code == 200, page.text
        r = self.client.post("/pair", data={"token": token}, follow_redirects=False)
        if r.status_code == 303:
            self.load_csrf()
        return r

    def pair_with_code(self, code: str):
        r = self.client.post("/pair", data={"code": code}, follow_redirects=False)
        if r.status_code == 303:
            self.load_csrf()
        return r

    def load_csrf(self) -> None:
        page = self.client.get("/tablet")
        assert page.status_code == 200, page.text
        self.csrf = re.search(r'<meta name="tablet-csrf" content="([0-9a-f]+)">', page.text).group(1)

    def state(self):
        r = self.client.get("/tablet/api/state")
        assert r.status_code == 200, r.text
        return r.json()

    def answer(self, body: dict, key: str | None = None):
        return self.client.post(
            "/tablet/api/answers",
            json=body,
            headers={"Idempotency-Key": key or str(uuid.uuid4()), "X-CSRF-Token": self.csrf},
        )

    def undo(self, trial_id: int, key: str):
        return self.client.post(
            "/tablet/api/undo", json={"trial_id": trial_id, "key": key}, headers={"X-CSRF-Token": self.csrf}
        )


def offer(api, session_id: int) -> dict:
    r = api.post(f"/api/v1/sessions/{session_id}/pairing")
    assert r.status_code == 201, r.text
    return r.json()


def paired_tablet(app, api, session_id: int) -> Tablet:
    tablet = Tablet(app)
    r = tablet.pair_with_url(offer(api, session_id)["url"])
    assert r.status_code == 303, r.text
    return tablet


def started_session(api, **kwargs):
    """A session whose first trial has run and awaits responses: (session, trial)."""
    s = make_session(api, **kwargs)
    _, t = current(api, s["id"])
    run(api, t["id"])
    return s, t
