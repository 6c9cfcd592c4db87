"""Through a real `assistlab serve`: X-Forwarded-For is believed only from ASSISTLAB_TRUSTED_PROXIES,
and no pairing token reaches the access log."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import urllib.error
import urllib.parse
import urllib.request

import pytest

from tests.support.server import LiveServer


def _post(url: str, body: dict, headers: dict | None = None) -> tuple[int, dict]:
    request = urllib.request.Request(
        url, data=json.dumps(body).encode(), headers={"content-type": "application/json", **(headers or {})}
    )
    try:
        with urllib.request.urlopen(request, timeout=30) as r:
            return r.status, json.loads(r.read() or b"{}")
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read() or b"{}")


def _server(database_url, tmp_path, **env) -> LiveServer:
    server = LiveServer(database_url, tmp_path / "data", log_level="info", extra_env=env)
    (tmp_path / "data").mkdir(exist_ok=True)
    server.start()
    return server


def _create_user(database_url, tmp_path, name: str, password: str) -> None:
    env = {
        "ASSISTLAB_DATABASE_URL": database_url,
        "ASSISTLAB_DATA_DIR": str(tmp_path / "data"),
        "ASSISTLAB_ENVIRONMENT": "test",
    }
    r = subprocess.run(
        [sys.executable, "-m", "app.cli", "create-user", name, "--password-stdin"],
        input=password + "\n",
        capture_output=True,
        text=True,
        env={**os.environ, **env},
        timeout=120,
    )
    assert r.returncode == 0, r.stderr


def _throttled_after_failures(server: LiveServer, forwarded_for) -> bool:
    """Three wrong passwords, each claiming another X-Forwarded-For: is the fourth attempt delayed?"""
    for n in range(3):
        status, _ = _post(
            server.url + "/api/v1/auth/login",
            {"username": "victim", "password": "wrong-password"},
            {"X-Forwarded-For": forwarded_for(n)},
        )
        assert status == 401
    status, _ = _post(
        server.url + "/api/v1/auth/login",
        {"username": "victim", "password": "wrong-password"},
        {"X-Forwarded-For": forwarded_for(3)},
    )
    return status == 429


@pytest.mark.parametrize("trusted", ["", "127.0.0.1"])
def test_x_forwarded_for_is_believed_only_from_trusted_proxies(database_url, tmp_path, trusted):
    _create_user(database_url, tmp_path, "victim", "victim-password-1")
    server = _server(database_url, tmp_path, ASSISTLAB_TRUSTED_PROXIES=trusted)
    try:
        throttled = _throttled_after_failures(server, lambda n: f"198.51.100.{n}")
    finally:
        server.kill()
    # untrusted (the default): every claimed address is this one connection's, and it waits;
    # behind a trusted proxy on this host, four clients made one attempt each.
    assert throttled is (trusted == "")


def test_no_pairing_token_reaches_the_access_log(database_url, tmp_path):
    _create_user(database_url, tmp_path, "alice", "alice-password-1")
    server = _server(database_url, tmp_path)
    try:
        status, login = _post(server.url + "/api/v1/auth/login", {"username": "alice", "password": "alice-password-1"})
        assert status == 200
        # a bearer token (minting needs a password session: use the CLI's)
        env = {
            **os.environ,
            "ASSISTLAB_DATABASE_URL": database_url,
            "ASSISTLAB_DATA_DIR": str(tmp_path / "data"),
            "ASSISTLAB_ENVIRONMENT": "test",
        }
        token = subprocess.run(
            [sys.executable, "-m", "app.cli", "create-token", "alice"], capture_output=True, text=True, env=env
        ).stdout.strip()
        auth = {"Authorization": f"Bearer {token}"}
        status, experiment = _post(server.url + "/api/v1/experiments", {"name": "E", "preset": "rahman2011-exp1"}, auth)
        assert status == 201, experiment
        status, subject = _post(server.url + "/api/v1/subjects", {"code": "S01", "consent": {"by": "test"}}, auth)
        status, session = _post(
            server.url + f"/api/v1/experiments/{experiment['id']}/sessions", {"subject_id": subject["id"]}, auth
        )
        assert status == 201, session
        status, offer = _post(server.url + f"/api/v1/sessions/{session['id']}/pairing", {}, auth)
        assert status == 201, offer
        link, _, pairing_token = offer["url"].partition("#")
        with urllib.request.urlopen(link, timeout=30) as page:  # what the tablet (or a preview) fetches
            assert page.status == 200
        form = urllib.parse.urlencode({"token": pairing_token}).encode()
        request = urllib.request.Request(server.url + "/pair", data=form)
        opener = urllib.request.build_opener(
            type("NoRedirect", (urllib.request.HTTPRedirectHandler,), {"redirect_request": lambda *a, **k: None})
        )
        try:
            opener.open(request, timeout=30)
        except urllib.error.HTTPError as exc:
            assert exc.code == 303  # paired
    finally:
        server.kill()
    log = server.log_path.read_text()
    assert '"GET /pair HTTP/1.1" 200' in log and '"POST /pair HTTP/1.1" 303' in log  # the access log is on
    assert pairing_token not in log
