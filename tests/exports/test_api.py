"""The export endpoint and the report page: auth, ids, formats, streaming, the self-contained HTML."""

from __future__ import annotations

import csv
import io
import re

import pytest

from app.reports.render import REPORT_CSP


@pytest.mark.parametrize(
    "path", ["/api/v1/experiments/1/export?format=long", "/experiments/1/report", "/api/v1/experiments/1/analysis"]
)
def test_anonymous_is_401(client, study, path):
    assert client.get(path).status_code == 401


def test_unknown_experiment_404_and_bad_format_422(api, study):
    assert api.get("/api/v1/experiments/999/export?format=long").status_code == 404
    assert api.get("/experiments/999/report").status_code == 404
    r = api.get(f"/api/v1/experiments/{study}/export?format=xlsx")
    assert r.status_code == 422 and "format" in r.text
    assert api.get(f"/api/v1/experiments/{study}/export").status_code == 422
    assert api.get("/api/v1/experiments/0/export?format=long").status_code == 422
    r = api.get(f"/experiments/{study}/report?trials=1,x")
    assert r.status_code == 422 and "trials" in r.json()["detail"]
    r = api.get(f"/experiments/{study}/report?trials=99999")
    assert r.status_code == 422


def test_export_streams_each_format(api, study):
    r = api.get(f"/api/v1/experiments/{study}/export?format=long")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    assert 'filename="Study.long.csv"' in r.headers["content-disposition"]
    rows = list(csv.DictReader(io.StringIO(r.text)))
    assert len({(x["subject"], x["trial"]) for x in rows}) == 18
    for fmt, media in (
        ("wide", "text/csv"),
        ("json", "application/json"),
        ("signals", "application/zip"),
        ("bids", "application/zip"),
    ):
        r = api.get(f"/api/v1/experiments/{study}/export?format={fmt}")
        assert r.status_code == 200 and r.headers["content-type"].startswith(media), fmt
        assert len(r.content) > 100


def test_report_page_is_self_contained_with_its_own_csp(api, study):
    r = api.get(f"/experiments/{study}/report")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert r.headers["content-security-policy"] == REPORT_CSP
    html = r.text
    for expected in (
        "Table 2",
        "Table 3",
        "Table 4",
        "Table 5",
        "Figure 8",
        "Figure 9.1",
        "Method",
        "randomized block",
        "3.35 (0.10)",
        "+2.00 (0.00)",
        "@media print",
        "Experiment seed",
    ):
        assert expected in html, expected
    assert html.count("<svg") == 1 + 3  # Fig. 8 and one trajectory per box size
    assert "<script" not in html and "<link" not in html
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:|//)""", html)
    assert not re.search(r"url\((?!#)", html)  # no external CSS resources


def test_report_trials_param_and_analysis_json_agree(api, study):
    t = api.get("/api/v1/sessions/1").json()["trials"][2]["id"]
    r = api.get(f"/experiments/{study}/report?trials={t}")
    assert r.status_code == 200 and r.text.count("Figure 9.") == 1 and "Subject S01, trial 3 (attempt 1)" in r.text
    body = api.get(f"/api/v1/experiments/{study}/analysis").json()
    assert {"summaries", "anovas"} <= set(body)
    plf = [
        s for s in body["summaries"] if s["measure"] == "peak_load_force" and s["m1_kg"] == 0.5 and s["size"] == "large"
    ][0]
    assert plf["mean"] == pytest.approx(3.35)


def test_a_signed_out_browser_is_sent_to_the_login_page_and_back(client, study):
    r = client.get(
        f"/experiments/{study}/report?trials=1",
        follow_redirects=False,
        headers={"Accept": "text/html,application/xhtml+xml,*/*;q=0.8"},
    )
    assert r.status_code == 303
    assert r.headers["location"] == f"/login?next=%2Fexperiments%2F{study}%2Freport%3Ftrials%3D1"
    # a script without a token still gets the JSON 401
    r = client.get(f"/experiments/{study}/report", headers={"Accept": "application/json"})
    assert r.status_code == 401 and r.json()["code"] == "unauthorized"
