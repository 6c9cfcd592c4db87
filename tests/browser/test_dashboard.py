"""The experimenter dashboard in Chromium against the real server: the session runner's path
(sim rig), faults and reruns, pause/resume, reload and restart mid-session, CSRF on every
htmx write, no CSP violations; and the live trace on the paced simulation."""

from __future__ import annotations

import json
import re
import time

from app.protocols import get_preset
from tests.browser.conftest import PASSWORD

VIEWPORT = {"width": 1280, "height": 800}


class Watch:
    """Console CSP violations, page errors, and every htmx write with its CSRF header."""

    def __init__(self, page):
        self.csp: list[str] = []
        self.errors: list[str] = []
        self.writes: list[tuple[str, str | None]] = []
        page.on("console", self._console)
        page.on("pageerror", lambda exc: self.errors.append(str(exc)))
        page.on("request", self._request)

    def _console(self, msg):
        text = msg.text
        if "Content Security Policy" in text or "Refused to" in text:
            self.csp.append(text)
        elif msg.type == "error" and "Failed to load resource" not in text:
            self.errors.append(text)

    def _request(self, request):
        headers = request.headers
        if request.method == "POST" and headers.get("hx-request") == "true":
            self.writes.append((request.url, headers.get("x-csrf-token")))

    def check(self, csrf: str):
        assert not self.csp, self.csp
        assert not self.errors, self.errors
        assert self.writes, "no htmx write was seen"
        missing = [url for url, token in self.writes if token != csrf]
        assert not missing, f"htmx writes without the session's CSRF token: {missing}"


def login(page, server):
    page.goto(server.url + "/")
    assert "/login" in page.url
    page.fill("#username", "experimenter")
    page.fill("#password", PASSWORD)
    page.click("button[type=submit]")
    page.wait_for_url(server.url + "/")


def csrf_cookie(context) -> str:
    return next(c["value"] for c in context.cookies() if c["name"] == "assistlab_csrf")


def trial_state(page) -> dict:
    el = page.locator("#trial-state")
    return {
        "id": el.get_attribute("data-trial-id"),
        "state": el.get_attribute("data-trial-state"),
        "slot": el.get_attribute("data-slot"),
        "attempt": el.get_attribute("data-attempt"),
    }


def wait_trial(page, state: str, timeout: float = 30_000):
    page.wait_for_selector(f'#trial-state[data-trial-state="{state}"]', timeout=timeout)


def answer(context, trial_id: str, body: dict, key: str):
    """What the tablet sends (the tablet half has its own browser tests)."""
    r = context.request.post(
        f"/api/v1/trials/{trial_id}/responses",
        data=json.dumps(body),
        headers={"content-type": "application/json", "Idempotency-Key": key, "X-CSRF-Token": csrf_cookie(context)},
    )
    assert r.status in (200, 201), r.text()


def test_session_runner_path(live_server, new_context, shot):
    context = new_context(viewport=VIEWPORT, base_url=live_server.url)
    page = context.new_page()
    watch = Watch(page)
    login(page, live_server)
    shot(page, "experiments-empty")

    # an experiment from the chapter's preset, two subjects
    page.click("#new-experiment")
    page.fill("#name", "")
    page.click("#create-experiment")
    assert page.locator("#error-name").is_visible()  # the API's message, beside the field
    page.fill("#name", "Rahman 2011 Exp 1 replication")
    page.select_option("#preset", "rahman2011-exp1")
    page.click("#create-experiment")
    page.wait_for_url(re.compile(r"/experiments/\d+$"))
    experiment_url = page.url
    for code in ("S01", "S02"):
        page.goto(live_server.url + "/subjects")
        page.fill("#code", code)
        page.check("#consent")
        page.click("#register-subject")
        page.wait_for_selector(f"#subjects >> text={code}")
    shot(page, "subjects")

    page.goto(experiment_url)
    page.select_option("#subject_id", label="S01")
    page.click("#start-session")
    page.wait_for_url(re.compile(r"/sessions/\d+$"))
    assert trial_state(page)["slot"] == "1" and trial_state(page)["state"] == "pending"
    assert page.locator("#trial-condition").inner_text().startswith("m1 = ")
    assert page.locator("#tablet-status").inner_text().strip() == "not paired"
    shot(page, "session-ready")

    # run trial 1 on the simulation: metrics, then the subject's answers arrive live
    page.click("#run-button")
    wait_trial(page, "awaiting_responses")
    page.wait_for_selector("#metrics")
    page.wait_for_selector('#trace[data-state="drawn"]')
    first = trial_state(page)
    answer(context, first["id"], {"kind": "maneuverability", "value": 2}, "t1-m")
    t0 = time.monotonic()
    page.wait_for_selector("#responses li", timeout=2_000)
    shown_after = time.monotonic() - t0
    assert shown_after < 2.0
    assert page.locator("#handover").get_attribute("data-reference-label") == "A"
    shot(page, "trial-awaiting-answers")

    # reload mid-trial: the same trial, its answers and its trace come back from the server
    page.reload()
    assert trial_state(page) == first
    assert page.locator("#responses li").count() == 1
    page.wait_for_selector('#trace[data-state="drawn"]')
    answer(context, first["id"], {"kind": "weight_judgement", "reference_kg": 0.1, "judgement": "same"}, "t1-w0")
    page.wait_for_selector('#trial-state[data-slot="2"][data-trial-state="pending"]', timeout=3_000)
    assert page.locator("#session-progress").get_attribute("value") == "1"

    # the keyboard shortcut runs trial 2
    page.keyboard.press("r")
    wait_trial(page, "awaiting_responses")
    second = trial_state(page)
    assert second["slot"] == "2"

    # pause: runs are refused until resumed
    page.click("#pause-button")
    page.wait_for_selector('#session-status[data-status="paused"]')
    shot(page, "paused")
    page.click("#resume-button")
    page.wait_for_selector('#session-status[data-status="running"]')

    # a spoiled trial is re-run; the old attempt stays in the record
    page.once("dialog", lambda dialog: dialog.accept())
    page.click("#rerun-button")
    page.wait_for_selector('#trial-state[data-attempt="2"][data-trial-state="pending"]')
    assert page.locator("#attempts tr.superseded").count() == 1

    # server restart mid-session (SIGKILL): the page comes back to the same trial
    before = trial_state(page)
    live_server.restart()
    page.reload()
    # The 1 s poll failed while the server was down (htmx:sendError): expected, not a page bug.
    watch.errors = [e for e in watch.errors if not e.startswith(("htmx:sendError", "htmx:afterRequest"))]
    assert trial_state(page) == before
    page.click("#run-button")
    wait_trial(page, "awaiting_responses")

    # abandon needs a reason and a confirmation
    page.click(".danger-zone summary")
    page.fill("#abandon-reason", "pilot run ends here")
    page.once("dialog", lambda dialog: dialog.accept())
    page.click("#abandon-form button[type=submit]")
    page.wait_for_selector('#session-status[data-status="abandoned"]')
    shot(page, "abandoned")
    watch.check(csrf_cookie(context))


def _faulting_protocol() -> dict:
    doc = get_preset("rahman2011-exp1").model_dump(mode="json")
    doc["mass_conditions"] = doc["mass_conditions"][:2]
    doc["box_sizes"] = doc["box_sizes"][:1]
    doc["rig"]["stroke"] = 0.01  # the simulated push goes past 1 cm: "stroke exceeded"
    return doc


def test_fault_rerun_and_dry_run(live_server, new_context, shot):
    context = new_context(viewport=VIEWPORT, base_url=live_server.url)
    page = context.new_page()
    watch = Watch(page)
    login(page, live_server)

    page.goto(live_server.url + "/experiments/new")
    page.fill("#name", "Short stroke")
    page.check("input[name=source][value=json]")
    page.fill("#protocol_json", json.dumps(_faulting_protocol()))
    page.click("#create-experiment")
    page.wait_for_url(re.compile(r"/experiments/\d+$"))
    experiment_url = page.url
    page.goto(live_server.url + "/subjects")
    page.fill("#code", "S01")
    page.check("#consent")
    page.click("#register-subject")
    page.wait_for_selector("#subjects >> text=S01")
    page.goto(experiment_url)
    page.select_option("#subject_id", label="S01")
    page.click("#start-session")
    page.wait_for_url(re.compile(r"/sessions/\d+$"))
    page.click("#run-button")
    wait_trial(page, "faulted")
    assert "stroke exceeded" in page.locator("#fault-reason").inner_text()
    shot(page, "faulted")
    page.once("dialog", lambda dialog: dialog.accept())
    page.click("#rerun-button")
    page.wait_for_selector('#trial-state[data-attempt="2"][data-trial-state="pending"]')
    assert "stroke exceeded" in page.locator("#attempts tr.superseded").inner_text()

    # a dry run with a virtual subject of the chapter's full protocol, from its experiment page
    page.goto(live_server.url + "/experiments/new")
    page.fill("#name", "Exp 1 dry run")
    page.click("#create-experiment")
    page.wait_for_url(re.compile(r"/experiments/\d+$"))
    page.click("#create-dry-run")
    page.wait_for_url(re.compile(r"/sessions/\d+$"))
    page.wait_for_selector("#dry-run-active, #session-complete")
    shot(page, "dry-run-progress")
    page.wait_for_selector('#session-status[data-status="complete"]', timeout=120_000)
    assert page.locator("#dry-run-progress").get_attribute("value") == "36"
    shot(page, "dry-run-complete")
    page.click(f"text={page.locator('p.muted.small a').inner_text()}")
    page.wait_for_selector("#sessions-table")
    shot(page, "experiment-page")
    page.goto(live_server.url + "/")
    shot(page, "experiments")
    watch.check(csrf_cookie(context))


def test_live_trace_on_the_paced_simulation(live_server, new_context, shot, monkeypatch):
    # Two worker processes: the trace streams from whichever one the browser reaches.
    monkeypatch.setenv("ASSISTLAB_RIG", "sim-paced")
    live_server.workers = 2
    live_server.restart()
    context = new_context(viewport=VIEWPORT, base_url=live_server.url)
    page = context.new_page()
    watch = Watch(page)
    login(page, live_server)
    page.goto(live_server.url + "/experiments/new")
    page.fill("#name", "Live")
    page.click("#create-experiment")
    page.wait_for_url(re.compile(r"/experiments/\d+$"))
    experiment_url = page.url
    page.goto(live_server.url + "/subjects")
    page.fill("#code", "S01")
    page.check("#consent")
    page.click("#register-subject")
    page.wait_for_selector("#subjects >> text=S01")
    page.goto(experiment_url)
    page.select_option("#subject_id", label="S01")
    page.click("#start-session")
    page.wait_for_url(re.compile(r"/sessions/\d+$"))
    page.click("#run-button")
    # while the trial runs, points arrive and the chart grows
    page.wait_for_selector('#trace[data-state="live"][data-points]', timeout=30_000)
    # (polled from here: the page's CSP forbids the eval that wait_for_function would need)
    counts = []
    while trial_state(page)["state"] == "running" and len(counts) < 400:
        counts.append(int(page.locator("#trace").get_attribute("data-points") or 0))
        if counts[-1] > 150:
            break
        page.wait_for_timeout(50)
    assert trial_state(page)["state"] == "running" and counts[-1] > 150 and counts[0] < counts[-1], counts
    shot(page, "live-trace")
    wait_trial(page, "awaiting_responses", timeout=60_000)
    page.wait_for_selector('#trace[data-state="drawn"]')
    assert page.locator("#trace").get_attribute("data-points") == "501"
    shot(page, "trace-complete")
    watch.check(csrf_cookie(context))
