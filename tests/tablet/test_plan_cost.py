"""The tablet's prompt plan costs work linear in the trial's prompts, and is computed after the
answer's transaction: a long valid protocol (20 criteria, constant stimuli with 26 references
× 50 repeats: 1,321 prompts) must not make each tap replay the trial once per prompt."""

from __future__ import annotations

import pytest
from sqlalchemy import func, select

from app.protocols import Protocol, instruments
from app.responses.models import Response
from app.tablet import service as tablet
from tests.sessions.helpers import small_protocol
from tests.tablet.helpers import paired_tablet, started_session

CRITERIA = [f"c{i:02d}" for i in range(20)]
REFERENCES = [round(0.01 + 0.002 * i, 3) for i in range(26)]
REPEATS = 50
PROMPTS = 1 + len(CRITERIA) + len(REFERENCES) * REPEATS


def _long_protocol() -> Protocol:
    doc = small_protocol(
        instruments={
            "maneuverability": True,
            "performance": {"criteria": CRITERIA},
            "weight_estimation": {"method": "constant_stimuli", "references_kg": REFERENCES, "repeats": REPEATS},
        }
    )
    return Protocol.model_validate(doc)


@pytest.fixture
def applied(monkeypatch):
    """Counts the answers the protocol's rules check (real or assumed): the plan's unit of work."""
    calls = [0]
    real = instruments._apply

    def counting(state, answer):
        calls[0] += 1
        return real(state, answer)

    monkeypatch.setattr(instruments, "_apply", counting)
    return calls


@pytest.mark.nodb
@pytest.mark.parametrize("given", [0, 1, 21, 700, PROMPTS - 1])
def test_the_plan_checks_each_answer_once(applied, given):
    protocol = _long_protocol()
    prompts = instruments.upcoming_prompts(protocol, [], trial_seed=7, assume=tablet._placeholder)
    assert len(prompts) == PROMPTS
    answers = [_answer(p) for p in prompts[:given]]
    applied[0] = 0
    plan = tablet.prompt_plan(protocol, answers, trial_seed=7)
    assert len(plan) == PROMPTS - given
    assert [p.get("reference_label") for p in plan] == [p.reference_label for p in prompts[given:]]
    # replayed once, then one assumed answer per remaining prompt: linear (the quadratic
    # plan checked sum(range(PROMPTS)), about 870,000 answers, for the empty trial)
    assert applied[0] == PROMPTS


def _answer(prompt) -> dict:
    if prompt.kind == "maneuverability":
        return {"kind": "maneuverability", "value": 1}
    if prompt.kind == "performance":
        return {"kind": "performance", "criterion": prompt.criterion, "value": 1}
    return {"kind": "weight_judgement", "reference_kg": prompt.reference_kg, "judgement": "lighter"}


def test_a_tap_is_stored_before_its_plan_is_computed(app, api, database, monkeypatch):
    """The answer's transaction has committed (another connection sees it) when the plans are computed."""
    doc = _long_protocol().model_dump(mode="json")
    s, t = started_session(api, protocol=doc)
    tab = paired_tablet(app, api, s["id"])
    seen: list[int] = []
    real = tablet.prompt_plan

    def watched(*args, **kwargs):
        with database.unit_of_work(write=False) as db:
            seen.append(db.scalar(select(func.count()).select_from(Response).where(Response.trial_id == t["id"])))
        return real(*args, **kwargs)

    monkeypatch.setattr(tablet, "prompt_plan", watched)
    r = tab.answer({"trial_id": t["id"], "kind": "maneuverability", "value": 2})
    assert r.status_code == 201, r.text
    assert len(r.json()["state"]["prompts"]) == PROMPTS - 1
    assert seen == [1, 1]  # the plan and the undo plan, each after the commit
    undone = tab.undo(t["id"], r.json()["state"]["undo"]["key"])
    assert undone.status_code == 200, undone.text
    assert len(undone.json()["state"]["prompts"]) == PROMPTS
