"""New experiment's protocol source, the session form (consent, no preselection, pilots), the export and comparison controls."""

from __future__ import annotations

import json
import re

from tests.web.conftest import created_id, form_post
from tests.web.test_pages import _experiment, _session, _small, _subject


def test_a_pasted_protocol_is_used_even_with_the_preset_selected(browser_client):
    doc = {**_small(), "title": "Pasted, not the preset"}
    r = form_post(
        browser_client,
        "/experiments/new",
        {"name": "Pasted", "source": "preset", "preset": "rahman2011-exp1", "protocol_json": json.dumps(doc)},
    )
    experiment_id = created_id(r)
    e = browser_client.get(f"/api/v1/experiments/{experiment_id}").json()
    assert e["protocol"]["title"] == "Pasted, not the preset" and e["n_conditions"] == 2


def test_a_chosen_file_is_used_even_with_the_preset_selected(browser_client):
    doc = {**_small(), "title": "From the file"}
    r = browser_client.post(
        "/experiments/new",
        data={"csrf_token": browser_client.cookies.get("assistlab_csrf"), "name": "Filed", "source": "preset"},
        files={"protocol_file": ("protocol.json", json.dumps(doc).encode(), "application/json")},
        follow_redirects=False,
    )
    experiment_id = created_id(r)
    assert browser_client.get(f"/api/v1/experiments/{experiment_id}").json()["protocol"]["title"] == "From the file"


def test_both_a_file_and_pasted_json_with_the_preset_selected_is_refused(browser_client):
    r = browser_client.post(
        "/experiments/new",
        data={
            "csrf_token": browser_client.cookies.get("assistlab_csrf"),
            "name": "Both",
            "source": "preset",
            "protocol_json": json.dumps(_small()),
        },
        files={"protocol_file": ("protocol.json", json.dumps(_small()).encode(), "application/json")},
        follow_redirects=False,
    )
    assert r.status_code == 422 and "select the one to use" in r.text
    assert browser_client.get("/api/v1/experiments").json() == []  # nothing made from the preset


def test_every_control_of_new_experiment_has_a_label(browser_client):
    html = browser_client.get("/experiments/new").text
    for control in ("protocol_file", "protocol_json", "name", "description", "seed"):
        assert f'<label for="{control}"' in html, control
    assert 'id="source-rule"' in html


def test_the_session_form_preselects_no_subject_and_offers_no_virtual_one_for_a_person(browser_client):
    experiment_id = _experiment(browser_client)
    _subject(browser_client, "S01")
    form_post(browser_client, f"/experiments/{experiment_id}/dry-run", {})  # makes a virtual subject
    other = _experiment(browser_client, name="Other")
    html = browser_client.get(f"/experiments/{other}").text
    select = re.search(r'<select id="subject_id".*?</select>', html, re.S).group(0)
    assert '<option value="" selected disabled>' in select
    assert select.count("selected") == 1
    assert re.search(
        r'<optgroup label="Virtual subjects \(dry runs only\)">\s*<option value="\d+" data-virtual', select
    )
    # no subject chosen: the field names the rule, and no session is made
    r = form_post(browser_client, f"/experiments/{other}/sessions", {"subject_id": "", "operator": "person"})
    assert r.status_code == 422 and "subject_id" in r.text
    virtual_id = re.search(r'<option value="(\d+)" data-virtual', select).group(1)
    r = form_post(browser_client, f"/experiments/{other}/sessions", {"subject_id": virtual_id, "operator": "person"})
    assert r.status_code == 422 and "virtual subject" in r.text


def test_a_subject_without_consent_cannot_start_a_person_session_from_the_page(browser_client):
    experiment_id = _experiment(browser_client)
    r = form_post(browser_client, "/subjects", {"code": "N01"})
    assert r.status_code == 303
    subject = next(s for s in browser_client.get("/api/v1/subjects").json() if s["code"] == "N01")
    html = browser_client.get(f"/experiments/{experiment_id}").text
    assert re.search(rf'<option value="{subject["id"]}" disabled>N01 \(no consent recorded\)', html)
    r = form_post(browser_client, f"/experiments/{experiment_id}/sessions", {"subject_id": str(subject["id"])})
    assert r.status_code == 422 and "no recorded consent" in r.text


def test_a_pilot_is_started_from_the_page(browser_client):
    experiment_id = _experiment(browser_client)
    subject_id = _subject(browser_client, "P01")
    r = form_post(
        browser_client, f"/experiments/{experiment_id}/sessions", {"subject_id": str(subject_id), "pilot": "on"}
    )
    session_id = created_id(r)
    assert browser_client.get(f"/api/v1/sessions/{session_id}").json()["pilot"] is True
    assert 'data-pilot="true"' in browser_client.get(f"/experiments/{experiment_id}").text


def test_json_bids_and_comparison_controls(browser_client):
    first = _experiment(browser_client, name="Exp 1")
    second = _experiment(browser_client, name="Exp 2", preset="rahman2011-exp2")
    html = browser_client.get(f"/experiments/{first}").text
    for fmt in ("json", "bids"):
        href = re.search(rf'id="export-{fmt}"', html) and re.search(
            rf'href="(/api/v1/experiments/{first}/export\?format={fmt})" id="export-{fmt}"', html
        )
        assert href, fmt
        assert browser_client.get(href.group(1)).status_code == 200
    form = re.search(
        r'<form method="get" action="(/experiments/\d+/report)" class="row small panel" id="compare-form">.*?</form>',
        html,
        re.S,
    )
    assert form and form.group(1) == f"/experiments/{first}/report"
    assert f'<option value="{second}">Exp 2</option>' in form.group(0)
    report = browser_client.get(form.group(1), params={"compare": second})
    assert report.status_code == 200 and "Exp 2" in report.text


def test_the_optimize_preset_makes_an_experiment_whose_runner_shows_the_search(browser_client):
    assert '<option value="rahman2011-optimize"' in browser_client.get("/experiments/new").text
    experiment_id = _experiment(browser_client, name="Best assist", preset="rahman2011-optimize")
    assert browser_client.get(f"/experiments/{experiment_id}").status_code == 200
    session_id = _session(browser_client, experiment_id, _subject(browser_client, "O01"))
    html = browser_client.get(f"/sessions/{session_id}").text
    assert 'id="optimize"' in html and html.count('class="optimize-progress" value="0" max="20"') == 3
    assert "Search trial 1 of 20" in html and "the setting is proposed when the trial runs" in html
