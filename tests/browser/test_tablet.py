"""The subject tablet in Chromium against the real server: paired from the session runner, a
whole 36-trial session answered by tapping, answers given offline, reload and restart
mid-trial, undo, and the subject cookie kept out of the dashboard and the API."""

from __future__ import annotations

import time

import httpx

from app.protocols import get_preset
from tests.browser.conftest import PASSWORD

PORTRAIT = {"width": 768, "height": 1024}
LANDSCAPE = {"width": 1024, "height": 768}
DASHBOARD = {"width": 1280, "height": 800}


class Api:
    """The experimenter's script: an API token made on the server's database."""

    def __init__(self, server):
        from app.accounts import service
        from app.db import Database

        db = Database(server.database_url)
        with db.unit_of_work() as s:
            _token, plaintext = service.create_api_token(s, "experimenter", name="browser-test", actor="test")
        db.dispose()
        self.http = httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {plaintext}"}, timeout=30)

    def post(self, path, body=None, expect=(200, 201, 202)):
        r = self.http.post(path, json=body)
        assert r.status_code in expect, r.text
        return r.json()

    def get(self, path):
        r = self.http.get(path)
        assert r.status_code == 200, r.text
        return r.json()

    def session(self, protocol: dict | None = None, codes=("S01",)) -> dict:
        body = (
            {"name": "Tablet test", "protocol": protocol}
            if protocol
            else {"name": "Exp 1", "preset": "rahman2011-exp1"}
        )
        e = self.post("/api/v1/experiments", body)
        subjects = [self.post("/api/v1/subjects", {"code": code, "consent": {"by": "test"}}) for code in codes]
        return self.post(f"/api/v1/experiments/{e['id']}/sessions", {"subject_id": subjects[0]["id"]})

    def current(self, session_id: int) -> tuple[dict, dict | None]:
        s = self.get(f"/api/v1/sessions/{session_id}")
        live = [t for t in s["trials"] if t["slot"] == s["current_slot"] and not t["superseded"]]
        return s, (live[-1] if live else None)

    def run(self, trial_id: int) -> dict:
        self.post(f"/api/v1/trials/{trial_id}/run")
        return self.wait_trial(trial_id, lambda t: t["state"] != "running")

    def wait_trial(self, trial_id: int, done, timeout: float = 30.0) -> dict:
        deadline = time.monotonic() + timeout
        while True:
            t = self.get(f"/api/v1/trials/{trial_id}")
            if done(t):
                return t
            assert time.monotonic() < deadline, t
            time.sleep(0.05)


def login(page, server):
    page.goto(server.url + "/")
    page.fill("#username", "experimenter")
    page.fill("#password", PASSWORD)
    page.click("button[type=submit]")
    page.wait_for_url(server.url + "/")


def watch_errors(page) -> list[str]:
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.on(
        "console",
        lambda msg: (
            errors.append(msg.text) if ("Content Security Policy" in msg.text or "Refused to" in msg.text) else None
        ),
    )
    return errors


def tap(tablet, text: str):
    """Tap the choice button whose label is ``text`` (Playwright waits out the tap guard)."""
    tablet.locator(".tablet-choice", has_text=text).first.tap()


def question(tablet) -> str:
    return tablet.locator(".tablet-question").inner_text(timeout=15_000)


def series_for(i: int) -> list[str]:
    """The judgements of trial i: stops by "same", by "heavier", censored below, censored above."""
    if i == 5:
        return ["lighter"] * 10
    if i % 6 == 0:
        return ["lighter", "the same"]
    return ["the same"] if i % 2 else ["heavier"]


def test_whole_session_on_the_tablet(live_server, new_context, shot):
    api = Api(live_server)
    session = api.session(codes=("S01", "S02"))
    sid = session["id"]

    dashboard = new_context(viewport=DASHBOARD, base_url=live_server.url).new_page()
    dash_errors = watch_errors(dashboard)
    login(dashboard, live_server)
    dashboard.goto(f"/sessions/{sid}")
    dashboard.click("#pair-button")
    dashboard.wait_for_selector("#pairing-qr")
    code = dashboard.locator("#pairing-code").inner_text().replace("\u00a0", "").replace(" ", "")
    url = dashboard.locator("#pairing-url").inner_text().strip()
    assert len(code) == 6 and url.startswith(live_server.url + "/pair#")
    dashboard.wait_for_function(
        "() => { const img = document.querySelector('#pairing-qr');"
        " return img && img.complete && img.naturalWidth > 0; }"
    )
    shot(dashboard, "dashboard-pairing")

    tablet_ctx = new_context(viewport=PORTRAIT, has_touch=True, is_mobile=True, base_url=live_server.url)
    tablet = tablet_ctx.new_page()
    tab_errors = watch_errors(tablet)
    tablet.goto(url)
    tablet.click("#pair-confirm")  # opening the link spends nothing: only the confirm button pairs
    tablet.wait_for_url(live_server.url + "/tablet")
    tablet.wait_for_selector("text=Waiting for the next trial")
    dashboard.wait_for_selector('#tablet-status[data-paired="true"][data-online="true"]', timeout=10_000)
    shot(tablet, "portrait-waiting")

    for i in range(36):
        if i < 4 or i == 35:
            dashboard.wait_for_selector(
                f'#trial-state[data-slot="{i + 1}"][data-trial-state="pending"]', timeout=15_000
            )
            trial_id = int(dashboard.locator("#trial-state").get_attribute("data-trial-id"))
            dashboard.click("#run-button")
        else:
            # The runner's Run button is clicked above; the trials between run through the
            # API so the test stays within its time budget (the dashboard polls every 1 s).
            _, trial = api.current(sid)
            trial_id = trial["id"]
            api.post(f"/api/v1/trials/{trial_id}/run")
        assert question(tablet) == "How easy and comfortable was it to manipulate the box?"
        if i == 0:
            assert tablet.locator(".tablet-choice").count() == 5
            assert tablet.locator(".tablet-progress").inner_text() == "Trial 1 of 36"
            shot(tablet, "portrait-maneuverability")
        tap(tablet, ["very easy", "easy", "borderline", "uneasy"][i % 4])
        for n, judgement in enumerate(series_for(i)):
            tablet.wait_for_selector(f".tablet-reference-label:text-is('{'ABCDEFGHIJ'[n]}')")
            if i == 0 and n == 0:
                assert question(tablet) == "Is the box heavier than, the same as, or lighter than this reference?"
                dashboard.wait_for_selector("#handover", timeout=5_000)
                shot(tablet, "portrait-reference")
                shot(dashboard, "dashboard-handover")
            tap(tablet, judgement)
        api.wait_trial(trial_id, lambda t: t["state"] == "complete")
        if i == 0:
            tablet.wait_for_selector("text=Thank you")
            shot(tablet, "portrait-thanks")

    tablet.wait_for_selector("text=The session is complete", timeout=15_000)
    shot(tablet, "portrait-complete")
    s = api.get(f"/api/v1/sessions/{sid}")
    assert s["status"] == "complete" and s["slots_complete"] == 36
    trials = [api.get(f"/api/v1/trials/{t['id']}") for t in s["trials"]]
    for i, t in enumerate(trials):
        kinds = [r["kind"] for r in t["responses"]]
        assert kinds == ["maneuverability"] + ["weight_judgement"] * len(series_for(i)), (i, kinds)
    dashboard.wait_for_selector('#session-status[data-status="complete"]', timeout=10_000)
    assert not tab_errors, tab_errors
    assert not dash_errors, dash_errors


def test_thank_you_stays_until_the_next_trial_runs(live_server, new_context):
    api = Api(live_server)
    s = api.session()
    _, tablet = _pair(api, live_server, new_context, s["id"], PORTRAIT)
    _, trial = api.current(s["id"])
    api.run(trial["id"])
    tap(tablet, "easy")
    tablet.wait_for_selector(".tablet-reference-label:text-is('A')")
    tap(tablet, "the same")  # ends the series: the trial is answered
    api.wait_trial(trial["id"], lambda t: t["state"] == "complete")
    # the tablet's polls bring the next (pending) trial: the screen still thanks the subject
    for _ in range(2):
        with tablet.expect_response(lambda r: r.url.endswith("/tablet/api/state") and r.ok):
            pass
        assert tablet.locator(".tablet-calm-title").inner_text() == "Thank you"
    _, following = api.current(s["id"])
    api.run(following["id"])
    assert question(tablet) == "How easy and comfortable was it to manipulate the box?"


def _protocol() -> dict:
    """Two trials with maneuverability, three performance criteria and the descending series."""
    doc = get_preset("rahman2011-exp1").model_dump(mode="json")
    doc["mass_conditions"] = doc["mass_conditions"][:2]
    doc["box_sizes"] = doc["box_sizes"][:1]
    doc["instruments"]["performance"] = {"criteria": ["motion", "safety", "stability"]}
    return doc


def _pair(api, live_server, new_context, sid, viewport, shot=None):
    """A tablet context paired by the link, or (with ``shot``) by typing the code at /pair."""
    offer = api.post(f"/api/v1/sessions/{sid}/pairing")
    ctx = new_context(viewport=viewport, has_touch=True, base_url=live_server.url)
    page = ctx.new_page()
    if shot is None:
        page.goto(offer["url"])
        page.tap("#pair-confirm")  # the link only shows the confirm button: a preview spends nothing
    else:
        page.goto(live_server.url + "/pair")
        page.fill("#pair-code", offer["code"][:3].lower() + " " + offer["code"][3:])
        shot(page, "pair-by-code")
        page.tap("#pair-code-form button[type=submit]")
    page.wait_for_url(live_server.url + "/tablet")
    return ctx, page


def test_offline_answers_are_kept_and_sent_once(live_server, new_context, shot):
    api = Api(live_server)
    s = api.session(protocol=_protocol())
    ctx, tablet = _pair(api, live_server, new_context, s["id"], LANDSCAPE, shot)
    errors = watch_errors(tablet)
    _, trial = api.current(s["id"])
    api.run(trial["id"])
    assert question(tablet) == "How easy and comfortable was it to manipulate the box?"
    shot(tablet, "landscape-maneuverability")

    ctx.set_offline(True)
    tap(tablet, "very easy")
    assert tablet.locator(".tablet-criterion").inner_text() == "MOTION"
    assert question(tablet) == "How do you rate the system on motion?"
    assert tablet.locator(".tablet-choice").count() == 7
    tap(tablet, "better")
    tablet.wait_for_selector(".tablet-criterion:text-is('Safety')")
    tap(tablet, "good")
    tablet.wait_for_selector(".tablet-criterion:text-is('Stability')")
    tablet.wait_for_selector("#tablet-connection:not([hidden])", timeout=10_000)
    assert tablet.locator("#tablet-pending").inner_text() == "3 answers waiting to be sent"
    shot(tablet, "landscape-offline")
    assert api.get(f"/api/v1/trials/{trial['id']}")["responses"] == []

    ctx.set_offline(False)
    tablet.wait_for_selector("#tablet-connection[hidden]", state="attached", timeout=15_000)
    tablet.wait_for_function("() => document.getElementById('tablet-pending').textContent === ''", timeout=15_000)
    responses = api.get(f"/api/v1/trials/{trial['id']}")["responses"]
    assert [(r["kind"], r["criterion"], r["value"]) for r in responses] == [
        ("maneuverability", None, 2.0),
        ("performance", "motion", 2.0),
        ("performance", "safety", 1.0),
    ]
    assert len({r["idempotency_key"] for r in responses}) == 3
    assert tablet.locator(".tablet-criterion").inner_text() == "STABILITY"
    shot(tablet, "landscape-performance")
    # The rest of the trial, for a landscape look at a reference.
    tap(tablet, "alike")
    tablet.wait_for_selector(".tablet-reference-label:text-is('A')")
    shot(tablet, "landscape-reference")
    assert not errors, errors


def test_reload_restart_undo_and_no_way_out(live_server, new_context, shot):
    api = Api(live_server)
    s = api.session(protocol=_protocol())
    ctx, tablet = _pair(api, live_server, new_context, s["id"], PORTRAIT)
    _, trial = api.current(s["id"])
    api.run(trial["id"])
    tap(tablet, "borderline")
    tablet.wait_for_selector(".tablet-criterion:text-is('Motion')")
    tap(tablet, "best")
    tablet.wait_for_selector(".tablet-criterion:text-is('Safety')")
    tablet.wait_for_function("() => document.getElementById('tablet-pending').textContent === ''")

    # Reload mid-trial: the same prompt, and undo still knows the last answer.
    tablet.reload()
    tablet.wait_for_selector(".tablet-criterion:text-is('Safety')")
    # The whole page (HTML, CSS, scripts) stays under the 100 KB.
    weight = tablet.evaluate(
        "() => performance.getEntriesByType('navigation').concat("
        "performance.getEntriesByType('resource')).reduce((n, e) => n + e.encodedBodySize, 0)"
    )
    assert 20_000 < weight <= 100_000, weight
    loaded = tablet.evaluate("() => performance.getEntriesByType('resource').map(e => e.name)")
    assert any(n.endswith("/static/js/tablet.js") for n in loaded) and any(n.endswith("/app.css") for n in loaded)
    assert not any("htmx" in n for n in loaded), loaded  # the tablet runs on tablet.js alone
    shot(tablet, "portrait-undo-available")
    tablet.click("#tablet-undo")
    tablet.wait_for_selector(".tablet-criterion:text-is('Motion')")
    api.wait_trial(trial["id"], lambda t: [r["kind"] for r in t["responses"]] == ["maneuverability"])
    tap(tablet, "worse")
    tablet.wait_for_selector(".tablet-criterion:text-is('Safety')")

    # The server goes away mid-trial: the tablet keeps the answer and sends it once the server is back.
    live_server.kill()
    tap(tablet, "bad")
    tablet.wait_for_selector(".tablet-criterion:text-is('Stability')")
    tablet.wait_for_selector("#tablet-connection:not([hidden])", timeout=10_000)
    live_server.start()
    tablet.wait_for_function("() => document.getElementById('tablet-pending').textContent === ''", timeout=20_000)
    responses = api.get(f"/api/v1/trials/{trial['id']}")["responses"]
    assert [(r["criterion"], r["value"]) for r in responses] == [(None, 0.0), ("motion", -2.0), ("safety", -1.0)]
    tablet.reload()
    tablet.wait_for_selector(".tablet-criterion:text-is('Stability')")

    # A double tap stores one answer and does not answer the next prompt.
    tablet.locator(".tablet-choice", has_text="alike").dblclick()
    tablet.wait_for_selector(".tablet-reference-label:text-is('A')")
    tablet.wait_for_function("() => document.getElementById('tablet-pending').textContent === ''")
    time.sleep(0.5)
    responses = api.get(f"/api/v1/trials/{trial['id']}")["responses"]
    assert [(r["kind"], r["criterion"]) for r in responses][-1] == ("performance", "stability")
    assert len(responses) == 4 and tablet.locator(".tablet-reference-label").inner_text() == "A"

    # The subject cookie opens neither the dashboard nor the API.
    for path in (
        "/",
        f"/sessions/{s['id']}",
        "/api/v1/experiments",
        f"/api/v1/sessions/{s['id']}",
        f"/api/v1/trials/{trial['id']}",
    ):
        r = ctx.request.get(live_server.url + path, max_redirects=0)
        assert r.status == 403, (path, r.status)
    cookie = next(c for c in ctx.cookies() if c["name"] == "assistlab_tablet")
    assert cookie["httpOnly"] and cookie["sameSite"] == "Lax"
    assert tablet.evaluate("() => document.cookie").find("assistlab_tablet") < 0
