"""Optimize sessions through the API: each trial's setting replayed from the stored answers,
faults and re-runs, the confirmation block, the rig running the proposed masses."""

from __future__ import annotations

import re

import pytest

from app.protocols import OptimizeTrial, Protocol, confirm_stimulus, get_preset, objective_value, optimize_run
from app.responses import adaptive, optimize
from app.responses import service as answers
from app.sessions import service as sessions
from app.sessions.models import LOST_RUN_FAULT
from tests.sessions.helpers import current, make_session, run

BUDGET = 5


def optimize_protocol(*, budget=BUDGET, initial=2, repetitions=1, boxes=1, duration_s=0.3):
    """The preset on ``boxes`` box sizes with a small budget: quick sessions."""
    doc = get_preset("rahman2011-optimize").model_dump(mode="json")
    doc["box_sizes"] = doc["box_sizes"][:boxes]
    doc["trial_duration_s"] = duration_s
    doc["optimize"].update(budget=budget, initial=initial)
    doc["optimize"]["confirmation"]["repetitions"] = repetitions
    return doc


def rate(api, trial, value, key):
    r = api.post(
        f"/api/v1/trials/{trial['id']}/responses",
        json={"kind": "maneuverability", "value": value},
        headers={"Idempotency-Key": key},
    )
    assert r.status_code == 201, r.text
    return r


def _expected_next(protocol, session, box, done, faulted=()):
    trials = [OptimizeTrial(point=t["stimulus"]["point"], answers=answers, metrics=t["metrics"]) for t, answers in done]
    return optimize_run(protocol, box, session_seed=session["seed"], trials=trials, faulted=list(faulted))


def _search(api, session, protocol, n, ratings=(2, -1, 1, 0, -2, 1)):
    """Run and rate ``n`` search trials, checking each stimulus against a replay; returns them."""
    done = []
    for i in range(n):
        _, trial = current(api, session["id"])
        trial = run(api, trial["id"])
        assert trial["state"] == "awaiting_responses"
        stimulus = trial["stimulus"]
        assert stimulus["kind"] == "optimize" and stimulus["phase"] == "search" and stimulus["proposal"] == i
        expected = _expected_next(protocol, session, trial["condition"]["size"], done)
        assert stimulus == expected.next.to_dict()
        answers = [{"kind": "maneuverability", "value": ratings[i % len(ratings)]}]
        rate(api, trial, answers[0]["value"], f"k-{trial['id']}")
        done.append((api.get(f"/api/v1/trials/{trial['id']}").json(), answers))
    return done


def test_each_search_trial_runs_the_setting_replayed_from_the_stored_answers(api, database):
    doc = optimize_protocol()
    protocol = Protocol.model_validate(doc)
    session = make_session(api, protocol=doc)
    assert session["n_slots"] == BUDGET + 2
    done = _search(api, session, protocol, 4)
    # The rig ran the proposed masses, not the placeholder of the pseudo-condition.
    for trial, _ in done:
        model = trial["provenance"]["model"]
        assert model["mass_law"]["m1"] == pytest.approx(trial["stimulus"]["masses"]["m1"])
        assert model["params"]["m2"] == pytest.approx(trial["stimulus"]["masses"]["m2"])
    points = {tuple(sorted(t["stimulus"]["point"].items())) for t, _ in done}
    assert len(points) == 4, "each proposal is a new setting"
    # A "restart": nothing remembered in the process, a fresh unit of work; the run is the same.
    box = done[0][0]["condition"]["size"]
    expected = _expected_next(protocol, session, box, done)
    optimize._RUNS.clear()
    with database.unit_of_work(write=False) as db:
        s = sessions.get_session(db, session["id"])
        again = optimize.box_run(db, protocol, s, box)
    assert again.next == expected.next and again.recommended == expected.recommended
    assert [p for p, _ in again.observations] == [t["stimulus"]["point"] for t, _ in done]
    # The runner shows the search: its progress, the best with its SD and interval, the map.
    page = api.get(f"/sessions/{session['id']}").text
    box_html = re.search(r'<div class="optimize-box current" data-box="(.*?)".*?</figure>', page, re.S)
    assert box_html is not None and box_html.group(1) == box, page
    html = box_html.group(0)
    assert f'<progress class="optimize-progress" value="4" max="{BUDGET}">' in html
    assert f"<strong>4</strong> of {BUDGET} search trials" in html
    best = expected.recommended
    assert f"<strong>{best.predicted:.2f} ± {best.predicted_sd:.2f}</strong>" in html
    for name, (lo, hi) in best.interval.items():
        assert f'data-name="{name}"' in html and f"{lo:.4g} – {hi:.4g}" in html
    assert html.count('class="tried"') == 4 and 'class="best"' in html
    assert f"search 1 · m1 = {done[0][0]['stimulus']['point']['m1']:.4g}, m2 = " in page  # the Attempts table
    # ... and the next trial presents it.
    _, trial = current(api, session["id"])
    trial = run(api, trial["id"])
    assert trial["stimulus"] == expected.next.to_dict()
    page = api.get(f"/sessions/{session['id']}").text
    assert f"Search trial 5 of {BUDGET}" in page and f"m1 = {trial['stimulus']['point']['m1']:.4g} kg" in page


def test_a_faulted_trial_is_not_counted_and_a_rerun_replaces_its_predecessor(api, database):
    doc = optimize_protocol()
    protocol = Protocol.model_validate(doc)
    session = make_session(api, protocol=doc)
    done = _search(api, session, protocol, 2)
    # Trial 3 faults the rig: it is not in the replay, and its re-run presents the same
    # proposal (index 2) at another setting, away from the one that faulted.
    _, trial = current(api, session["id"])
    with database.unit_of_work() as db:  # the run starts, then the rig faults
        adaptive.begin_run(db, trial["id"], actor="test")
        sessions.record_run_outcome(
            db, trial["id"], metrics=None, signals=None, signals_encoding=None, n_samples=0, provenance={}, fault="test"
        )
    first = api.get(f"/api/v1/trials/{trial['id']}").json()
    assert first["state"] == "faulted" and first["stimulus"]["proposal"] == 2
    with database.unit_of_work(write=False) as db:
        s = sessions.get_session(db, session["id"])
        assert len(optimize.box_run(db, protocol, s, first["condition"]["size"]).observations) == 2
    r = api.post(f"/api/v1/trials/{trial['id']}/rerun", json={"reason": ""})
    assert r.status_code in (200, 201), r.text
    _, again = current(api, session["id"])
    again = run(api, again["id"])
    faulted = [first["stimulus"]["point"]]
    box = first["condition"]["size"]
    assert again["stimulus"]["proposal"] == 2 and again["stimulus"]["point"] != first["stimulus"]["point"]
    assert again["stimulus"] == _expected_next(protocol, session, box, done, faulted).next.to_dict()
    rate(api, again, 2, "k-again")
    done.append((api.get(f"/api/v1/trials/{again['id']}").json(), [{"kind": "maneuverability", "value": 2}]))
    # A completed trial re-run (a mis-tap): the new rating replaces the old one in the replay.
    _, nxt = current(api, session["id"])
    r = api.post(f"/api/v1/trials/{again['id']}/rerun", json={"reason": "mis-tap"})
    assert r.status_code in (200, 201), r.text
    _, redo = current(api, session["id"])
    redo = run(api, redo["id"])
    assert redo["stimulus"] == again["stimulus"]
    rate(api, redo, -2, "k-redo")
    done[-1] = (api.get(f"/api/v1/trials/{redo['id']}").json(), [{"kind": "maneuverability", "value": -2}])
    box = redo["condition"]["size"]
    with database.unit_of_work(write=False) as db:
        replayed = optimize.box_run(db, protocol, sessions.get_session(db, session["id"]), box)
    assert len(replayed.observations) == 3
    # the objective of the rating -2 and the re-run's own metrics, not of the replaced +2
    redone = objective_value(protocol.optimize, [{"kind": "maneuverability", "value": -2}], done[-1][0]["metrics"])
    assert replayed.observations[-1][1] == pytest.approx(redone)
    assert replayed.next == _expected_next(protocol, session, box, done, faulted).next
    _, trial = current(api, session["id"])
    assert run(api, trial["id"])["stimulus"] == replayed.next.to_dict()


def test_a_lost_run_is_rerun_at_the_same_setting(api, database):
    # a run lost with its process says nothing of the setting: the re-run tries it again
    doc = optimize_protocol()
    protocol = Protocol.model_validate(doc)
    session = make_session(api, protocol=doc)
    _search(api, session, protocol, 2)
    _, trial = current(api, session["id"])
    with database.unit_of_work() as db:
        adaptive.begin_run(db, trial["id"], actor="test")
        sessions.record_run_outcome(
            db,
            trial["id"],
            metrics=None,
            signals=None,
            signals_encoding=None,
            n_samples=0,
            provenance={},
            fault=LOST_RUN_FAULT,
        )
    first = api.get(f"/api/v1/trials/{trial['id']}").json()
    assert first["state"] == "faulted"
    r = api.post(f"/api/v1/trials/{trial['id']}/rerun", json={"reason": ""})
    assert r.status_code in (200, 201), r.text
    _, again = current(api, session["id"])
    assert run(api, again["id"])["stimulus"] == first["stimulus"]


def test_the_confirmation_block_runs_the_recommendation_and_the_fixed_set(api):
    doc = optimize_protocol(budget=4, repetitions=2)
    protocol = Protocol.model_validate(doc)
    session = make_session(api, protocol=doc)
    done = _search(api, session, protocol, 4)
    box = done[0][0]["condition"]["size"]
    finished = _expected_next(protocol, session, box, done)
    assert finished.finished and finished.next is None
    arms = []
    for n in range(4):
        s, trial = current(api, session["id"])
        trial = run(api, trial["id"])
        stimulus = trial["stimulus"]
        arm = "recommended" if trial["condition_key"].startswith("optimize-best|") else "fixed"
        assert stimulus == confirm_stimulus(protocol, finished, arm).to_dict()
        masses = stimulus["masses"]
        assert trial["provenance"]["model"]["mass_law"]["m1"] == pytest.approx(masses["m1"])
        if arm == "fixed":
            assert (masses["m1"], masses["m2"]) == (protocol.compare_with.m1, protocol.compare_with.m2)
        arms.append(arm)
        rate(api, trial, 1, f"c-{n}")
    assert sorted(arms) == ["fixed", "fixed", "recommended", "recommended"]
    s = api.get(f"/api/v1/sessions/{session['id']}").json()
    assert s["status"] == "complete" and s["slots_complete"] == 8


def test_an_undone_answer_is_not_in_the_replay(api, database):
    doc = optimize_protocol()
    doc["instruments"]["performance"] = {"criteria": ["motion"]}
    doc["optimize"]["objective"] = {"maneuverability": 1.0, "performance": {"motion": 1.0}}
    protocol = Protocol.model_validate(doc)
    session = make_session(api, protocol=doc)
    _, trial = current(api, session["id"])
    trial = run(api, trial["id"])
    rate(api, trial, 2, "first")
    with database.unit_of_work() as db:  # the tablet's undo
        answers.retract_last_answer(db, trial["id"], "test")
    rate(api, trial, -2, "again")
    r = api.post(
        f"/api/v1/trials/{trial['id']}/responses",
        json={"kind": "performance", "criterion": "motion", "value": 3},
        headers={"Idempotency-Key": "motion"},
    )
    assert r.status_code == 201, r.text
    assert api.get(f"/api/v1/trials/{trial['id']}").json()["state"] == "complete"
    with database.unit_of_work(write=False) as db:
        replayed = optimize.box_run(db, protocol, sessions.get_session(db, session["id"]), trial["condition"]["size"])
    # rating −2 → 0, motion +3 → 1: the objective is their mean; the undone +2 is not counted
    assert [value for _, value in replayed.observations] == [pytest.approx(0.5)]


def test_a_warmed_replay_lets_the_trial_start_without_a_model_fit(api, database, monkeypatch):
    doc = optimize_protocol()
    protocol = Protocol.model_validate(doc)
    session = make_session(api, protocol=doc)
    _search(api, session, protocol, 3)
    _, trial = current(api, session["id"])
    with database.unit_of_work(write=False) as db:  # what a dry run does before its write turn
        s = sessions.get_session(db, session["id"])
        optimize.warm(db, protocol, s, sessions.get_trial(db, trial["id"]))

    def no_fit(*args, **kwargs):
        raise AssertionError("the model was fitted again in the write turn")

    monkeypatch.setattr(optimize, "optimize_run", no_fit)
    with database.unit_of_work() as db:
        started = adaptive.begin_run(db, trial["id"], actor="test")
        assert started.stimulus["proposal"] == 3 and started.state == "running"


def test_an_exponential_law_search_runs_the_proposed_law(api):
    doc = optimize_protocol()
    doc["optimize"].update(m1_kg=None, amplitude_kg=[0.2, 1.0], rate_per_s=[1.0, 10.0], floor_kg=0.5, m2_kg=0.03)
    doc["optimize"]["law"] = "exponential"
    session = make_session(api, protocol=doc)
    _, trial = current(api, session["id"])
    trial = run(api, trial["id"])
    point, law = trial["stimulus"]["point"], trial["provenance"]["model"]["mass_law"]
    assert set(point) == {"amplitude", "rate"}
    assert law["amplitude"] == pytest.approx(point["amplitude"]) and law["rate"] == pytest.approx(point["rate"])
    assert law["final"] == pytest.approx(0.5)
    page = api.get(f"/sessions/{session['id']}").text
    assert f"amplitude = {point['amplitude']:.4g} kg · rate = {point['rate']:.4g} 1/s" in page


@pytest.mark.parametrize("route", ["api", "page"])
def test_the_run_routes_fit_the_model_before_the_write_turn(api, monkeypatch, route):
    """Run (the API and the runner's button) fits an optimize trial's model in a read, so
    the write turn that starts the trial finds it remembered and holds the lock briefly."""
    doc = optimize_protocol()
    session = make_session(api, protocol=doc)
    _search(api, session, Protocol.model_validate(doc), 2)
    _, trial = current(api, session["id"])
    optimize._RUNS.clear()  # nothing remembered: as in a worker that has not shown the runner
    fits = []
    real_box_run = optimize.box_run

    def box_run(db, *args, **kwargs):
        fitted = optimize_run_calls.copy()
        run = real_box_run(db, *args, **kwargs)
        fits.extend(["write" if db.info.get("write") else "read"] * (len(optimize_run_calls) - len(fitted)))
        return run

    optimize_run_calls = []
    real_optimize_run = optimize.optimize_run

    def counted(*args, **kwargs):
        optimize_run_calls.append(1)
        return real_optimize_run(*args, **kwargs)

    monkeypatch.setattr(optimize, "box_run", box_run)
    monkeypatch.setattr(optimize, "optimize_run", counted)
    if route == "api":
        r = api.post(f"/api/v1/trials/{trial['id']}/run")
        assert r.status_code == 202, r.text
    else:
        r = api.post(f"/sessions/{session['id']}/trials/{trial['id']}/run")
        assert r.status_code == 200, r.text
    assert fits == ["read"]
    started = api.get(f"/api/v1/trials/{trial['id']}").json()
    assert started["stimulus"]["proposal"] == 2
