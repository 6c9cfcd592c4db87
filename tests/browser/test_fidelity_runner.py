"""In Chromium: the runner's fidelity badge and summary, and re-running a flagged trial with its reason."""

from __future__ import annotations

import json
import re

from tests.browser.test_allocation_and_rerun import _protocol, _register, _start
from tests.browser.test_dashboard import VIEWPORT, Watch, answer, csrf_cookie, login, trial_state, wait_trial


def test_a_flagged_trial_shows_why_and_is_re_run_with_that_reason(live_server, new_context, shot):
    context = new_context(viewport=VIEWPORT, base_url=live_server.url)
    page = context.new_page()
    watch = Watch(page)
    login(page, live_server)
    doc = _protocol("fixed")
    doc["fidelity"] = {"tracking_rms": 1e-5}  # a limit the simulated rig never meets: every trial is flagged
    page.goto(live_server.url + "/experiments/new")
    page.fill("#name", "Fidelity")
    page.fill("#protocol_json", json.dumps(doc))
    page.click("#create-experiment")
    page.wait_for_url(re.compile(r"/experiments/\d+$"))
    experiment_url = page.url
    _register(page, live_server, "S01")
    _start(page, experiment_url, "S01")

    page.click("#run-button")
    wait_trial(page, "awaiting_responses")
    first = trial_state(page)
    panel = page.locator("#fidelity")
    assert panel.get_attribute("data-flagged") == "true"
    assert "tracking error" in page.locator("#fidelity-reasons").inner_text()
    shot(page, "flagged-trial-metrics")

    answer(context, first["id"], {"kind": "maneuverability", "value": 2}, "f1-m")
    answer(context, first["id"], {"kind": "weight_judgement", "reference_kg": 0.1, "judgement": "same"}, "f1-w0")
    page.wait_for_selector('#trial-state[data-slot="2"][data-trial-state="pending"]')
    badge = page.locator(f'#attempts tr[data-trial-id="{first["id"]}"] .fidelity-badge')
    assert badge.get_attribute("data-fidelity") == "flagged" and "tracking error" in badge.get_attribute("title")
    summary = page.locator("#fidelity-summary")
    assert summary.get_attribute("data-checked") == "1" and "1 flagged" in summary.inner_text()
    # the re-run form of the flagged trial is open, its reason filled in
    assert page.locator("#rerun-complete-form").is_visible()
    assert page.locator("#rerun-reason").input_value().startswith("stimulus fidelity: ")
    shot(page, "flagged-trial-rerun-offered")
    page.click("#rerun-complete-button")
    page.wait_for_selector('#trial-state[data-slot="1"][data-attempt="2"][data-trial-state="pending"]')
    shot(page, "flagged-trial-rerun")
    watch.check(csrf_cookie(context))

    page.goto(experiment_url)
    assert page.locator("#compare-form #exclude-flagged").is_visible()
    shot(page, "report-options")
