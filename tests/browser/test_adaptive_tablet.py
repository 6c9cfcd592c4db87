"""Adaptive procedures in Chromium with a paired tablet: staircase, interleaved staircases,
QUEST+ and the method of limits, each answered by tapping for a few trials; the levels the
server presents are the procedure's, replayed from the stored answers."""

from __future__ import annotations

import pytest

from app.protocols import Protocol, adaptive_run
from tests.browser.test_tablet import DASHBOARD, PORTRAIT, Api, login, question, tap, watch_errors
from tests.sessions.helpers import adaptive_protocol

TRIALS = 3


@pytest.mark.parametrize("procedure", ["staircase", "interleaved", "quest", "limits"])
def test_adaptive_trials_answered_on_the_tablet(live_server, new_context, shot, procedure):
    doc = adaptive_protocol(procedure, duration_s=0.3)
    protocol = Protocol.model_validate(doc)
    rendered = protocol.instruments.adaptive.comparison.kind == "rendered"
    api = Api(live_server)
    session = api.session(protocol=doc)
    sid, n_slots = session["id"], session["n_slots"]

    dashboard = new_context(viewport=DASHBOARD, base_url=live_server.url).new_page()
    dash_errors = watch_errors(dashboard)
    login(dashboard, live_server)
    dashboard.goto(f"/sessions/{sid}")
    offer = api.post(f"/api/v1/sessions/{sid}/pairing")
    tablet = new_context(viewport=PORTRAIT, has_touch=True, is_mobile=True, base_url=live_server.url).new_page()
    tab_errors = watch_errors(tablet)
    tablet.goto(offer["url"])
    tablet.click("#pair-confirm")
    tablet.wait_for_url(live_server.url + "/tablet")
    tablet.wait_for_selector("text=Waiting for the next trial")

    answered: list[list[dict]] = []
    for i in range(TRIALS):
        dashboard.wait_for_selector(f'#trial-state[data-slot="{i + 1}"][data-trial-state="pending"]', timeout=15_000)
        assert f"Trial {i + 1} of at most {n_slots}" in dashboard.locator("#trial-state .slot").inner_text()
        trial_id = int(dashboard.locator("#trial-state").get_attribute("data-trial-id"))
        dashboard.click("#run-button")
        trial = api.wait_trial(trial_id, lambda t: t["state"] == "awaiting_responses")
        stimulus = trial["stimulus"]
        expected = adaptive_run(protocol, trial["condition_key"], session_seed=session["seed"], trials=answered)
        assert stimulus == expected.next.to_dict()  # the procedure's level, replayed from the answers
        # The runner says what to present; the tablet never shows the level or the interval.
        dashboard.wait_for_selector(f'#trial-state[data-slot="{i + 1}"][data-trial-state="awaiting_responses"]')
        said = dashboard.locator("#trial-stimulus").inner_text()
        if rendered:
            assert "two lifts" in said and f"{stimulus['level_kg']:.4g} kg" in said
            assert question(tablet) == "Which lift felt heavier, the first or the second?"
            assert tablet.locator(".tablet-choice").all_inner_texts() == ["The first", "The second"]
            answer = "first" if i % 2 else "second"
            if i == 0:
                shot(tablet, f"{procedure}-interval")
            tap(tablet, answer.capitalize())
            body = {"kind": "interval_judgement", "heavier": answer}
        else:
            assert f"hand over reference {stimulus['reference_label']}" in said
            assert question(tablet) == "Is the box heavier or lighter than this reference?"
            label = tablet.locator(".tablet-reference-label").inner_text()
            assert label == stimulus["reference_label"]
            dashboard.wait_for_selector(f"#handover[data-reference-label='{label}']")
            # The method of limits' first series descends while the box feels lighter than the
            # reference; the staircase turns at every answer.
            answer = ("lighter", "lighter", "heavier")[i] if procedure == "limits" else ("heavier", "lighter")[i % 2]
            if i == 0:
                shot(tablet, f"{procedure}-reference")
                shot(dashboard, f"{procedure}-handover")
            tap(tablet, answer)
            body = {"kind": "weight_judgement", "reference_kg": stimulus["level_kg"], "judgement": answer}
        assert f"of at most {n_slots}" in tablet.locator(".tablet-progress").inner_text()
        done = api.wait_trial(trial_id, lambda t: t["state"] == "complete")
        stored = done["responses"]
        assert [(r["kind"], r["judgement"]) for r in stored] == [(body["kind"], answer)]
        answered.append([body])
    if api.get(f"/api/v1/sessions/{sid}")["status"] == "complete":  # the run stopped on its reversals
        tablet.wait_for_selector("text=The session is complete")
    else:
        tablet.wait_for_selector("text=Waiting for the next trial")
    shot(tablet, f"{procedure}-after")
    assert not tab_errors, tab_errors
    assert not dash_errors, dash_errors
