"""HTTP-level promises: security headers, body limits, no 500 for odd input, OpenAPI paths."""

from __future__ import annotations


def test_security_headers(client):
    r = client.get("/healthz")
    assert r.status_code == 200
    csp = r.headers["content-security-policy"]
    assert "frame-ancestors 'none'" in csp and "unsafe-inline" not in csp
    assert r.headers["x-content-type-options"] == "nosniff"
    assert r.headers["referrer-policy"]


def test_oversized_body_is_413(api, settings):
    big = "x" * (settings.max_body_bytes + 10)
    r = api.post("/api/v1/subjects", content=big, headers={"content-type": "application/json"})
    assert r.status_code == 413 and "at most" in r.json()["detail"]


def test_wrong_content_type_and_malformed_json_are_422(api):
    r = api.post("/api/v1/subjects", content="code=S1", headers={"content-type": "text/plain"})
    assert r.status_code == 422
    r = api.post("/api/v1/subjects", content="{bad json", headers={"content-type": "application/json"})
    assert r.status_code == 422 and "JSON" in r.json()["detail"]


def test_huge_ids_are_not_500(api):
    for url in ("/api/v1/experiments/99999999999999999999", "/api/v1/trials/-1", "/api/v1/sessions/0"):
        r = api.get(url)
        assert r.status_code in (404, 422), (url, r.status_code)


def test_openapi_documents_the_issue_paths(client):
    paths = client.get("/openapi.json").json()["paths"]
    for path in [
        "/api/v1/auth/login",
        "/api/v1/auth/logout",
        "/api/v1/experiments",
        "/api/v1/experiments/{experiment_id}",
        "/api/v1/presets",
        "/api/v1/subjects",
        "/api/v1/subjects/{subject_id}",
        "/api/v1/experiments/{experiment_id}/sessions",
        "/api/v1/sessions/{session_id}",
        "/api/v1/trials/{trial_id}/run",
        "/api/v1/trials/{trial_id}/rerun",
        "/api/v1/trials/{trial_id}/responses",
    ]:
        assert path in paths, path
    assert set(paths["/api/v1/experiments/{experiment_id}"]) >= {"get", "patch", "delete"}


def test_a_failed_commit_is_never_acknowledged(app, token, monkeypatch):
    """The request's transaction commits before the response goes out: if the commit
    fails the client gets an error, not a 201 for data that was never stored."""
    from fastapi.testclient import TestClient
    from sqlalchemy.orm import Session

    real_commit = Session.commit

    def failing_commit(self):
        raise RuntimeError("disk full")

    with TestClient(app, raise_server_exceptions=False) as c:
        c.headers["Authorization"] = f"Bearer {token}"
        monkeypatch.setattr(Session, "commit", failing_commit)
        r = c.post("/api/v1/subjects", json={"code": "S1", "consent": {"by": "test"}})
        monkeypatch.setattr(Session, "commit", real_commit)
        assert r.status_code == 500 and "internal error" in r.json()["detail"]
        assert c.get("/api/v1/subjects").json() == []
