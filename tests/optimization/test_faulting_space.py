"""A search over a space with settings that fault the rig: it finishes, and never tries a faulted setting again."""

from __future__ import annotations

import numpy as np
import pytest

from app.optimization import virtual_search
from app.procedures import optimize as engine
from app.protocols import Protocol, get_preset, optimize_run
from app.protocols.optimize import _to_unit
from sim_backend import VirtualSubject

pytestmark = [pytest.mark.nodb]

BUDGET = 12


def _faulting_protocol(budget: int = BUDGET) -> Protocol:
    # a user's space reaching light, resistant settings the rig cannot render: below
    # m1 = 3.5 m2 (kg) the resistance of Eq. 3 is unstable at 1 kHz (a fault at step 0)
    doc = get_preset("rahman2011-optimize").model_dump(mode="json")
    doc["optimize"].update(m1_kg=[0.05, 2.4], m2_kg=[0.01, 0.09], budget=budget, initial=4)
    return Protocol.model_validate(doc)


def _rng(seed):
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, 1])))


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 2, 5])
def test_the_search_finishes_within_budget_and_never_retries_a_fault(seed):
    protocol = _faulting_protocol()
    spec = protocol.optimize
    subject = VirtualSubject(seed, "medium")
    trials, faulted = virtual_search(subject, protocol, "medium", session_seed=seed, rng=_rng(seed))
    # the budget counts the completed trials only; the faults are few and bounded
    assert len(trials) == BUDGET
    assert 1 <= len(faulted) <= BUDGET // 2, faulted
    # no faulted setting is proposed again: each later proposal keeps the radius from it
    order = [(p, True) for p in faulted] + [(t.point, False) for t in trials]
    units = [_to_unit(spec, p) for p, _ in order]
    for a in range(len(faulted)):
        for b in range(len(units)):
            if b != a:
                assert np.linalg.norm(units[a] - units[b]) >= engine.AVOID_RADIUS - 1e-9, (order[a], order[b])
    # the replay is a pure function of the stored answers, the faults and the seed
    first = optimize_run(protocol, "medium", session_seed=seed, trials=trials, faulted=faulted)
    again = optimize_run(protocol, "medium", session_seed=seed, trials=list(trials), faulted=list(faulted))
    assert first.recommended == again.recommended and first.finished
    assert np.linalg.norm(_to_unit(spec, first.recommended.point) - _to_unit(spec, faulted[0])) >= engine.AVOID_RADIUS


def test_a_faulted_proposal_is_replaced_by_one_away_from_it():
    # the initial design (no trial yet) and the model's phase (5 trials) alike: with the
    # point it would propose marked faulted, the search proposes another, at least the
    # radius away, under the same proposal index
    protocol = _faulting_protocol()
    spec = protocol.optimize
    five, _ = virtual_search(VirtualSubject(1, "medium"), _faulting_protocol(5), "medium", session_seed=1, rng=_rng(1))
    for trials in ([], five):
        proposed = optimize_run(protocol, "medium", session_seed=1, trials=trials).next.point
        moved = optimize_run(protocol, "medium", session_seed=1, trials=trials, faulted=[proposed]).next
        gap = np.linalg.norm(_to_unit(spec, moved.point) - _to_unit(spec, proposed))
        assert gap >= engine.AVOID_RADIUS and moved.proposal == len(trials)
