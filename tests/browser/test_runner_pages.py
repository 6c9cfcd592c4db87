"""The experimenter's pages in Chromium: a long name keeps the list in the window, pairing's
"Tablet paired." clears, the Abandon panel goes with the session, a faulted trial's trace
says it faulted, the previous trial's answers leave with it, the report link says it is
working, text contrast and the focus ring."""

from __future__ import annotations

import re
import time

from tests.browser.a11y import low_contrast, tab_to
from tests.browser.test_dashboard import VIEWPORT, Watch, csrf_cookie, login, trial_state, wait_trial
from tests.browser.test_tablet import Api


def start_session(page, server, name: str, code: str = "S01") -> str:
    page.goto(server.url + "/experiments/new")
    page.fill("#name", name)
    page.click("#create-experiment")
    page.wait_for_url(re.compile(r"/experiments/\d+$"))
    experiment_url = page.url
    page.goto(server.url + "/subjects")
    page.fill("#code", code)
    page.check("#consent")
    page.click("#register-subject")
    page.wait_for_selector(f"#subjects >> text={code}")
    page.goto(experiment_url)
    page.select_option("#subject_id", label=code)
    page.click("#start-session")
    page.wait_for_url(re.compile(r"/sessions/\d+$"))
    return experiment_url


def test_the_experimenter_pages(live_server, new_context, shot):
    context = new_context(viewport=VIEWPORT, base_url=live_server.url)
    page = context.new_page()
    watch = Watch(page)
    login(page, live_server)

    # A name without spaces wraps: the list stays within the window.
    long_name = "Replication" + "x" * 300
    experiment_url = start_session(page, live_server, long_name)
    page.goto(live_server.url + "/")
    shot(page, "experiments-long-name")
    assert page.evaluate("() => document.documentElement.scrollWidth") <= VIEWPORT["width"]
    page.goto(experiment_url)
    assert page.evaluate("() => document.documentElement.scrollWidth") <= VIEWPORT["width"]
    page.click("#sessions-table a[href^='/sessions/']")
    page.wait_for_url(re.compile(r"/sessions/\d+$"))
    session_id = int(page.url.rsplit("/", 1)[1])
    assert page.evaluate("() => document.documentElement.scrollWidth") <= VIEWPORT["width"]

    # Every text of the runner reads at 4.5:1 or better; the focus ring shows.
    assert not low_contrast(page), low_contrast(page)
    ring = tab_to(page, "#run-button")
    assert ring["style"] != "none" and ring["width"] >= 2 and ring["ratio"] >= 3, ring

    # Pairing: "Tablet paired." says so, then clears (the tablet status goes on saying it).
    page.click("#pair-button")
    page.wait_for_selector("#pairing-url")
    url = page.locator("#pairing-url").inner_text().strip()
    tablet = new_context(viewport={"width": 768, "height": 1024}, has_touch=True).new_page()
    tablet.goto(url)
    tablet.click("#pair-confirm")
    tablet.wait_for_url(live_server.url + "/tablet")
    page.wait_for_selector("#pairing-settled:text('Tablet paired.')", timeout=10_000)
    shot(page, "tablet-paired")
    page.wait_for_selector("#pairing-settled", state="hidden", timeout=10_000)
    assert page.locator("#tablet-status").get_attribute("data-paired") == "true"

    # The previous trial's answers leave the runner with it.
    api = Api(live_server)
    page.click("#run-button")
    wait_trial(page, "awaiting_responses")
    trial_id = trial_state(page)["id"]
    api.http.headers["Idempotency-Key"] = "k-rating"
    api.post(f"/api/v1/trials/{trial_id}/responses", {"kind": "maneuverability", "value": -1})
    page.wait_for_selector("#responses li[data-kind]")
    assert page.locator("#responses li").first.inner_text().split("\n")[-1].startswith("\u22121")
    shot(page, "answers")
    assert not low_contrast(page), low_contrast(page)  # the awaiting badge, the handover
    api.http.headers["Idempotency-Key"] = "k-series"
    api.post(
        f"/api/v1/trials/{trial_id}/responses", {"kind": "weight_judgement", "reference_kg": 0.1, "judgement": "same"}
    )
    page.wait_for_selector('#trial-state[data-slot="2"][data-trial-state="pending"]', timeout=10_000)
    time.sleep(1.5)  # a poll or two
    assert page.locator("#responses li").count() == 0
    assert page.locator("#pairing-settled").count() == 0  # still gone after the page's swaps
    shot(page, "next-trial")

    # The report link says it is working while the report is built.
    page.goto(experiment_url)

    # (the navigation itself is stopped here, after busy.js has seen the click)
    page.evaluate(
        "() => document.addEventListener('click', (e) => { if (e.target.closest('#report-link')) e.preventDefault(); })"
    )
    page.click("#report-link")
    link = page.locator("#report-link")
    assert link.get_attribute("aria-busy") == "true" and link.inner_text() == "Preparing the report…"
    shot(page, "report-busy")
    page.goto(experiment_url + "/report")
    page.wait_for_url(re.compile(r"/report$"))

    # Abandon: the panel goes with the session (no second, silent submit).
    page.goto(f"{live_server.url}/sessions/{session_id}")
    page.click("#abandon-panel summary")
    page.fill("#abandon-reason", "the subject had to leave")
    page.once("dialog", lambda dialog: dialog.accept())
    page.click("#abandon-form button[type=submit]")
    page.wait_for_selector('#session-status[data-status="abandoned"]')
    assert page.locator("#abandon-panel").count() == 0
    shot(page, "abandoned")
    watch.check(csrf_cookie(context))


def test_a_faulted_trial_says_so_on_its_trace(live_server, new_context, shot, monkeypatch):
    # A rig bridge nobody listens to: the trial faults before its first sample.
    monkeypatch.setenv("ASSISTLAB_RIG", "udp")
    monkeypatch.setenv("ASSISTLAB_RIG_PORT", "9")
    live_server.restart()
    context = new_context(viewport=VIEWPORT, base_url=live_server.url)
    page = context.new_page()
    login(page, live_server)
    start_session(page, live_server, "Fault")
    page.click("#run-button")
    wait_trial(page, "faulted", timeout=60_000)
    page.wait_for_selector('#trace[data-state="faulted"]', timeout=10_000)
    shot(page, "faulted-trace")
    visible = [t for t in page.locator("#trace .trace-empty").all() if t.is_visible()]
    assert [t.inner_text() for t in visible] == ["The rig faulted before its first sample: there is no trace to draw."]
    assert page.locator("#trace canvas").count() == 0  # no empty axes under the message
