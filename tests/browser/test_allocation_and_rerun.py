"""In Chromium: a Latin design's rows on the experiment page through a pilot and a dropout,
the session form, the export and comparison controls; re-running a completed trial on the runner."""

from __future__ import annotations

import json
import re

from app.protocols import get_preset
from tests.browser.test_dashboard import VIEWPORT, Watch, answer, csrf_cookie, login, trial_state, wait_trial


def _protocol(method: str = "latin_square") -> dict:
    doc = get_preset("rahman2011-exp1").model_dump(mode="json")
    doc["mass_conditions"] = doc["mass_conditions"][:3]
    doc["box_sizes"] = doc["box_sizes"][:1]
    doc["title"] = "Three conditions"
    doc["order"] = {"method": method, "seed": 3}
    return doc


def _register(page, server, code: str, consent: bool = True):
    page.goto(server.url + "/subjects")
    page.fill("#code", code)
    if consent:
        page.check("#consent")
    page.click("#register-subject")
    page.wait_for_selector(f"#subjects >> text={code}")


def _start(page, experiment_url: str, code: str, *, pilot: bool = False):
    page.goto(experiment_url)
    assert page.locator("#subject_id").input_value() == ""  # nothing preselected
    page.select_option("#subject_id", label=code)
    if pilot:
        page.check("#pilot")
    page.click("#start-session")
    page.wait_for_url(re.compile(r"/sessions/\d+$"))


def test_rows_through_a_pilot_and_a_dropout(live_server, new_context, shot):
    context = new_context(viewport=VIEWPORT, base_url=live_server.url)
    page = context.new_page()
    watch = Watch(page)
    login(page, live_server)

    # pasted JSON is used although the preset's radio stays selected
    page.click("#new-experiment")
    page.fill("#name", "Latin pilot")
    assert page.locator("input[name=source][value=preset]").is_checked()
    page.fill("#protocol_json", json.dumps(_protocol()))
    page.click("#create-experiment")
    page.wait_for_url(re.compile(r"/experiments/\d+$"))
    experiment_url = page.url
    assert "3 conditions" in page.locator("#protocol-summary").inner_text()

    for code in ("P01", "S01", "S02", "S03"):
        _register(page, live_server, code)
    _register(page, live_server, "N01", consent=False)

    page.goto(experiment_url)
    assert page.locator('#subject_id option:has-text("N01")').is_disabled()  # no consent, no session
    _start(page, experiment_url, "P01", pilot=True)
    _start(page, experiment_url, "S01")
    _start(page, experiment_url, "S02")
    page.click(".danger-zone summary")
    page.fill("#abandon-reason", "dropped out")
    page.once("dialog", lambda dialog: dialog.accept())
    page.click("#abandon-form button[type=submit]")
    page.wait_for_selector('#session-status[data-status="abandoned"]')
    _start(page, experiment_url, "S03")

    page.goto(experiment_url)
    rows = page.locator("#allocation-table tbody tr")
    assert [rows.nth(i).get_attribute("data-state") for i in range(3)] == ["filled", "refilled", "open"]
    assert "S02" in rows.nth(1).inner_text() and "S03" in rows.nth(1).inner_text()
    summary = page.locator("#allocation-summary").inner_text()
    assert "2 of 3 rows filled" in summary and "next enrolment takes row 3" in summary and "1 pilot" in summary
    assert page.locator('#sessions-table [data-pilot="true"]').count() == 1
    assert page.locator("#export-json").is_visible() and page.locator("#export-bids").is_visible()
    shot(page, "allocation")

    # the comparison with another experiment, from a control on the page
    page.goto(live_server.url + "/experiments/new")
    page.fill("#name", "Exp 2")
    page.select_option("#preset", "rahman2011-exp2")
    page.click("#create-experiment")
    page.wait_for_url(re.compile(r"/experiments/\d+$"))
    page.goto(experiment_url)
    page.select_option("#compare", label="Exp 2")
    page.click("#compare-report")
    page.wait_for_url(re.compile(r"/report\?compare=\d+"))
    assert "Exp 2" in page.content()
    watch.errors = [e for e in watch.errors if "Content Security Policy" not in e]
    assert not watch.errors, watch.errors


def test_rerun_a_completed_trial_from_the_runner(live_server, new_context, shot):
    context = new_context(viewport=VIEWPORT, base_url=live_server.url)
    page = context.new_page()
    watch = Watch(page)
    login(page, live_server)
    page.goto(live_server.url + "/experiments/new")
    page.fill("#name", "Rerun")
    page.fill("#protocol_json", json.dumps(_protocol("fixed")))
    page.click("#create-experiment")
    page.wait_for_url(re.compile(r"/experiments/\d+$"))
    experiment_url = page.url
    _register(page, live_server, "S01")
    _start(page, experiment_url, "S01")

    # trial 1 runs and is answered; the last answer was a mis-tap
    page.click("#run-button")
    wait_trial(page, "awaiting_responses")
    first = trial_state(page)
    answer(context, first["id"], {"kind": "maneuverability", "value": 2}, "t1-m")
    answer(context, first["id"], {"kind": "weight_judgement", "reference_kg": 0.1, "judgement": "same"}, "t1-w0")
    page.wait_for_selector('#trial-state[data-slot="2"][data-trial-state="pending"]')
    page.click("#rerun-complete summary")
    shot(page, "rerun-completed-form")
    page.click("#rerun-complete-button")
    assert page.locator("#rerun-complete-form").is_visible()  # the reason is required
    page.fill("#rerun-reason", "mis-tap on the last answer")
    page.click("#rerun-complete-button")
    page.wait_for_selector('#trial-state[data-slot="1"][data-attempt="2"][data-trial-state="pending"]')
    old = page.locator(f'#attempts tr[data-trial-id="{first["id"]}"]')
    assert "superseded" in (old.get_attribute("class") or "") and "complete" in old.inner_text()
    assert page.locator("#session-progress").get_attribute("value") == "0"

    # a spoiled attempt awaiting answers is re-run: it shows superseded, not awaiting responses
    page.click("#run-button")
    wait_trial(page, "awaiting_responses")
    spoiled = trial_state(page)
    page.once("dialog", lambda dialog: dialog.accept())
    page.click("#rerun-button")
    page.wait_for_selector('#trial-state[data-attempt="3"][data-trial-state="pending"]')
    row = page.locator(f'#attempts tr[data-trial-id="{spoiled["id"]}"]')
    assert "superseded" in row.inner_text() and "awaiting" not in row.inner_text()
    shot(page, "superseded-attempts")
    watch.check(csrf_cookie(context))
