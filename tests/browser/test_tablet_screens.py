"""The tablet's screens in Chromium: scale values by the pages' rule, text contrast, the focus
after each answer and its ring, and on a paced rig "Get ready" then "Go" beside the runner's
"Rig live", with a trace whose time axis grows and whose two y axes share their zero."""

from __future__ import annotations

from tests.browser.a11y import focus_ring, low_contrast, tab_to
from tests.browser.test_dashboard import VIEWPORT, login, trial_state
from tests.browser.test_tablet import LANDSCAPE, PORTRAIT, Api, _pair, _protocol, question, tap


def test_values_contrast_and_focus(live_server, new_context, shot):
    api = Api(live_server)
    s = api.session(protocol=_protocol())
    ctx, tablet = _pair(api, live_server, new_context, s["id"], PORTRAIT)
    tablet.wait_for_selector("text=Waiting for the next trial")
    assert not low_contrast(tablet), low_contrast(tablet)
    _, trial = api.current(s["id"])
    api.run(trial["id"])
    assert question(tablet) == "How easy and comfortable was it to manipulate the box?"
    values = tablet.locator(".tablet-choice-value").all_inner_texts()
    assert values == ["+2", "+1", "0", "\u22121", "\u22122"], values
    shot(tablet, "maneuverability")
    assert not low_contrast(tablet), low_contrast(tablet)

    # A keyboard answer: the ring shows on the choice, then the next question has the focus.
    ring = tab_to(tablet, ".tablet-choice")
    assert ring["style"] != "none" and ring["width"] >= 2 and ring["ratio"] >= 3, ring
    tablet.wait_for_selector("#tablet:not(.tablet-guard)")  # a new prompt's buttons ignore the first 300 ms
    tablet.keyboard.press("Enter")
    tablet.wait_for_selector(".tablet-criterion:text-is('Motion')")
    focused = focus_ring(tablet)
    assert focused is not None and "tablet-question" in focused["element"], focused
    tablet.keyboard.press("Tab")
    assert "tablet-choice" in focus_ring(tablet)["element"]  # on from the question to its first choice
    shot(tablet, "performance-focus")

    # Offline: "N answers waiting to be sent" reads at 4.5:1 too.
    ctx.set_offline(True)
    tap(tablet, "better")
    tablet.wait_for_selector(".tablet-criterion:text-is('Safety')")
    tablet.wait_for_selector("#tablet-pending:text('1 answer waiting to be sent')", timeout=10_000)
    tablet.wait_for_selector("#tablet-connection:not([hidden])", timeout=10_000)
    shot(tablet, "offline")
    assert not low_contrast(tablet), low_contrast(tablet)
    ctx.set_offline(False)
    tablet.wait_for_function("() => document.getElementById('tablet-pending').textContent === ''", timeout=20_000)
    # Undo gives the focus back to the question it returns to.
    tablet.click("#tablet-undo")
    tablet.wait_for_selector(".tablet-criterion:text-is('Motion')")
    assert "tablet-question" in focus_ring(tablet)["element"]


def test_go_and_rig_live_on_a_paced_rig(live_server, new_context, shot, monkeypatch):
    monkeypatch.setenv("ASSISTLAB_RIG", "sim-paced")
    live_server.restart()
    api = Api(live_server)
    protocol = _protocol()
    protocol["trial_duration_s"] = 4.0
    s = api.session(protocol=protocol)
    _, tablet = _pair(api, live_server, new_context, s["id"], LANDSCAPE)
    tablet.wait_for_selector("text=Waiting for the next trial")
    dashboard = new_context(viewport=VIEWPORT, base_url=live_server.url).new_page()
    login(dashboard, live_server)
    dashboard.goto(f"/sessions/{s['id']}")
    dashboard.wait_for_selector("#run-button")
    dashboard.click("#run-button")
    dashboard.wait_for_selector('#rig-live[data-live="true"]', timeout=30_000)
    tablet.wait_for_selector(".tablet-go-title:text-is('Go')", timeout=10_000)
    assert trial_state(dashboard)["state"] == "running"
    dashboard.wait_for_selector('#trace[data-state="live"][data-x-max]')
    x_max = [float(dashboard.locator("#trace").get_attribute("data-x-max"))]
    shot(dashboard, "rig-live")
    shot(tablet, "go")
    assert not low_contrast(tablet), low_contrast(tablet)
    dashboard.wait_for_timeout(600)
    x_max.append(float(dashboard.locator("#trace").get_attribute("data-x-max")))
    # The time axis follows the samples (not the trial's 4 s from the start) ...
    assert x_max[0] < x_max[1] < 4.0, x_max
    trace = dashboard.locator("#trace")
    # ... and load force and motion put their zero on one line.
    assert abs(float(trace.get_attribute("data-zero-force")) - float(trace.get_attribute("data-zero-motion"))) < 1
    dashboard.wait_for_selector('#trace[data-state="drawn"]', timeout=60_000)
    assert float(trace.get_attribute("data-x-max")) >= 3.9
    assert abs(float(trace.get_attribute("data-zero-force")) - float(trace.get_attribute("data-zero-motion"))) < 1
    assert question(tablet) == "How easy and comfortable was it to manipulate the box?"
    # the runner polls once a second: it says so within a poll of the tablet's question
    dashboard.wait_for_selector('#trial-state[data-trial-state="awaiting_responses"]', timeout=10_000)
    shot(dashboard, "trace-drawn")
