"""QUEST+: the level chosen is the brute-force minimum of the expected posterior entropy (Watson 2017)."""

from __future__ import annotations

import numpy as np
import pytest

from app.procedures import QuestParams, replay
from app.procedures.quest import psychometric


def test_joint_entropy_choices_match_a_brute_force_reference():
    stimuli = np.round(np.linspace(0.001, 0.012, 23), 6)
    pse = np.round(np.linspace(0.002, 0.011, 10), 6)
    jnd = np.array([0.0005, 0.001, 0.002])
    lapse = np.array([0.0, 0.05])
    ours = QuestParams(
        stimuli=tuple(stimuli), pse=tuple(pse), jnd=tuple(jnd), lapse=tuple(lapse), max_trials=12, entropy_of="all"
    )
    answers = []
    state = replay(ours, 0, [])
    prior = np.ones((pse.size, jnd.size, lapse.size))
    post = prior / prior.sum()
    grid = np.meshgrid(pse, jnd, lapse, indexing="ij")
    like = np.stack([psychometric(x, *grid) for x in stimuli])  # (S, P, J, L)
    rng = np.random.default_rng(1)
    for _ in range(12):
        # Reference: the expected entropy of the joint posterior, summed term by term.
        h = []
        for s in range(stimuli.size):
            out = 0.0
            for L in (like[s], 1 - like[s]):
                joint = post * L
                p = joint.sum()
                q_ = joint / p
                out += p * -(q_[q_ > 0] * np.log(q_[q_ > 0])).sum()
            h.append(out)
        assert state.next_trial().level == pytest.approx(stimuli[int(np.argmin(h))])
        heavier = bool(rng.random() < 0.5)
        s = int(np.argmin(h))
        post = post * (like[s] if heavier else 1 - like[s])
        post /= post.sum()
        answers.append("lighter" if heavier else "heavier")
        state = state.answer(answers[-1])
    np.testing.assert_allclose(state.posterior, post, rtol=1e-9, atol=1e-15)
