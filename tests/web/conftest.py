"""Fixtures of the page tests: a browser-like client signed in through the login page."""

from __future__ import annotations

import re

import pytest

from tests.conftest import make_user

PASSWORD = "correct horse battery"


def csrf_of(client) -> str:
    return client.cookies.get("assistlab_csrf")


@pytest.fixture
def browser_client(client, database):
    """The test client signed in as ``alice`` via POST /login (cookies, no bearer)."""
    make_user(database)
    r = client.post("/login", data={"username": "alice", "password": PASSWORD}, follow_redirects=False)
    assert r.status_code == 303, r.text
    return client


def htmx(client, method, url, **kwargs):
    """A request as htmx sends it: HX-Request and the CSRF header."""
    headers = {"HX-Request": "true", "X-CSRF-Token": csrf_of(client), **kwargs.pop("headers", {})}
    return client.request(method, url, headers=headers, **kwargs)


def form_post(client, url, data, **kwargs):
    return client.post(url, data={"csrf_token": csrf_of(client), **data}, follow_redirects=False, **kwargs)


def created_id(response) -> int:
    assert response.status_code == 303, response.text
    return int(re.search(r"/(\d+)$", response.headers["location"]).group(1))
