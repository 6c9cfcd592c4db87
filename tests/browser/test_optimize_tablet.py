"""An optimize session in Chromium with a paired tablet: the search's trials rated by tapping,
the runner's progress bar, current best and map, then the blinded confirmation block."""

from __future__ import annotations

from app.protocols import Protocol
from tests.browser.test_tablet import DASHBOARD, PORTRAIT, Api, login, question, tap, watch_errors
from tests.sessions.test_optimize import optimize_protocol

BUDGET, REPETITIONS = 4, 1
RATINGS = ("very easy", "uneasy", "easy", "borderline", "easy", "very easy")


def test_an_optimize_session_answered_on_the_tablet(live_server, new_context, shot):
    doc = optimize_protocol(budget=BUDGET, initial=2, repetitions=REPETITIONS)
    protocol = Protocol.model_validate(doc)
    box = protocol.box_sizes[0].name
    api = Api(live_server)
    session = api.session(protocol=doc)
    sid, n_slots = session["id"], session["n_slots"]
    assert n_slots == BUDGET + 2 * REPETITIONS

    dashboard = new_context(viewport=DASHBOARD, base_url=live_server.url).new_page()
    dash_errors = watch_errors(dashboard)
    login(dashboard, live_server)
    dashboard.goto(f"/sessions/{sid}")
    dashboard.wait_for_selector(f'.optimize-box[data-box="{box}"] .optimize-progress[value="0"][max="{BUDGET}"]')
    offer = api.post(f"/api/v1/sessions/{sid}/pairing")
    tablet = new_context(viewport=PORTRAIT, has_touch=True, is_mobile=True, base_url=live_server.url).new_page()
    tab_errors = watch_errors(tablet)
    tablet.goto(offer["url"])
    tablet.click("#pair-confirm")
    tablet.wait_for_url(live_server.url + "/tablet")
    tablet.wait_for_selector("text=Waiting for the next trial")

    for i in range(n_slots):
        dashboard.wait_for_selector(f'#trial-state[data-slot="{i + 1}"][data-trial-state="pending"]', timeout=30_000)
        assert f"Trial {i + 1} of {n_slots}" in dashboard.locator("#trial-state .slot").inner_text()
        trial_id = int(dashboard.locator("#trial-state").get_attribute("data-trial-id"))
        dashboard.click("#run-button")
        trial = api.wait_trial(trial_id, lambda t: t["state"] == "awaiting_responses", timeout=60)
        stimulus = trial["stimulus"]
        assert stimulus["kind"] == "optimize" and stimulus["phase"] == ("search" if i < BUDGET else "confirm")
        # The runner says what runs; the tablet asks the protocol's prompt and shows none of it.
        dashboard.wait_for_selector(f'#trial-state[data-slot="{i + 1}"][data-trial-state="awaiting_responses"]')
        said = dashboard.locator("#trial-condition").inner_text()
        if i < BUDGET:
            assert f"Search trial {i + 1} of {BUDGET}" in said and f"m1 = {stimulus['point']['m1']:.4g} kg" in said
        else:
            assert "Confirmation (blinded)" in said
        assert question(tablet) == "How easy and comfortable was it to manipulate the box?"
        assert tablet.locator(".tablet-choice").count() == 5
        screen = tablet.locator("body").inner_text()
        assert "kg" not in screen and "m1" not in screen and "heavier" not in screen.lower()
        if i == 0:
            shot(tablet, "optimize-rating")
        tap(tablet, RATINGS[i])
        api.wait_trial(trial_id, lambda t: t["state"] == "complete")
        if i == 1:
            # Two rated settings: the model's best with its uncertainty and its map, after a reload too.
            dashboard.reload()
            dashboard.wait_for_selector(f'.optimize-progress[value="2"][max="{BUDGET}"]', timeout=15_000)
            dashboard.wait_for_selector(".optimize-best .optimize-param[data-name='m1']")
            assert dashboard.locator("svg.surface-map circle.tried").count() == 2
        if i == BUDGET - 1:
            dashboard.wait_for_selector(f'.optimize-progress[value="{BUDGET}"][max="{BUDGET}"]', timeout=15_000)
            dashboard.wait_for_selector(f"svg.surface-map[data-points='{BUDGET}']")
            assert "Recommended setting" in dashboard.locator(".optimize-best").inner_text()
            shot(dashboard, "optimize-runner-search-done")

    tablet.wait_for_selector("text=The session is complete", timeout=15_000)
    dashboard.wait_for_selector('#session-status[data-status="complete"]', timeout=15_000)
    assert (
        f"Confirmation block: {2 * REPETITIONS} of {2 * REPETITIONS} trials"
        in dashboard.locator("#optimize").inner_text()
    )
    shot(dashboard, "optimize-runner-complete")
    s = api.get(f"/api/v1/sessions/{sid}")
    arms = [t["stimulus"]["arm"] for t in s["trials"][BUDGET:]]
    assert sorted(arms) == ["fixed"] * REPETITIONS + ["recommended"] * REPETITIONS
    assert not tab_errors, tab_errors
    assert not dash_errors, dash_errors
