"""The analysis of stored data against values computed by hand from the fabricated study."""

from __future__ import annotations

import itertools
from types import SimpleNamespace

import numpy as np
import pytest

from app.analysis import series_estimate
from app.exports import records as rec
from app.protocols import CHAPTER_REFERENCES_KG, Protocol, series_outcome
from app.reports.service import analyze
from tests.exports.helpers import tiny_protocol

REFS = sorted(CHAPTER_REFERENCES_KG, reverse=True)
# Perceived weight (kg) of subject i (0, 1, 2) per box: 'same' at reference 5 + i, but
# subject 2 judged the large box 'heavier' there: the midpoint (0.04 + 0.03) / 2.
PW = {"large": [0.05, 0.04, 0.035], "medium": [0.05, 0.04, 0.03], "small": [0.05, 0.04, 0.03]}
TOL = dict(rel=1e-12, abs=1e-12)


@pytest.fixture
def result(database, study):
    with database.unit_of_work(write=False) as db:
        return analyze(db, rec.resolve_experiment(db, study)).as_json()


def _summary(result, measure, m1, size, criterion=None):
    rows = [
        r
        for r in result["summaries"]
        if r["measure"] == measure and r["m1_kg"] == m1 and r["size"] == size and r["criterion"] == criterion
    ]
    assert len(rows) == 1
    return rows[0]


def test_metric_summaries_by_hand(result):
    # PLF = size base + 0.5·m1 + 0.1·subject: for (0.5, 0.03) large, 3.25 + {0, .1, .2}.
    s = _summary(result, "peak_load_force", 0.5, "large")
    assert s["n"] == 3 and s["mean"] == pytest.approx(3.35, **TOL) and s["sd"] == pytest.approx(0.1, **TOL)
    s = _summary(result, "peak_acceleration", 2.0, "small")
    assert s["mean"] == pytest.approx(0.2 * 3.1, **TOL) and s["sd"] == pytest.approx(0.02, **TOL)
    table = {(r["m1_kg"], r["size"]): r for r in result["measures"]["peak_velocity"]}
    assert table[(2.0, "medium")]["mean"] == pytest.approx(0.36, **TOL)


def test_maneuverability_table_2(result):
    man = result["maneuverability"]
    assert man["optimum"] == {"large": [[0.5, 0.03]], "medium": [[0.5, 0.03]], "small": [[0.5, 0.03]]}
    assert man["negative"]["large"] == [[2.0, 0.09]]
    worst = [r for r in man["rows"] if r["m1_kg"] == 2.0 and r["size"] == "large"][0]
    assert worst["mean"] == pytest.approx(-2 / 3, **TOL) and worst["sd"] == pytest.approx(np.sqrt(1 / 3), **TOL)
    assert worst["rank"] == 2 and worst["sign"] == "negative"


def test_perceived_weight_and_force_excess(result):
    rows = {(r["m1_kg"], r["size"]): r for r in result["perceived_weight"]}
    large = rows[(0.5, "large")]
    assert large["mean_kg"] == pytest.approx(np.mean(PW["large"]), **TOL)
    assert large["sd_kg"] == pytest.approx(np.std(PW["large"], ddof=1), **TOL)
    assert large["mean_N"] == pytest.approx(9.81 * np.mean(PW["large"]), **TOL)
    assert large["pct_of_m2g"] == pytest.approx(100 * np.mean(PW["large"]) / 0.03, **TOL)
    excess = {(r["m1_kg"], r["size"]): r for r in result["force_excess"]}
    plf = 2.0 + 0.5 * 2.0 + 0.1 * np.arange(3)
    want = plf - 9.81 * np.array(PW["small"])
    assert excess[(2.0, "small")]["mean"] == pytest.approx(want.mean(), **TOL)
    assert excess[(2.0, "small")]["sd"] == pytest.approx(want.std(ddof=1), **TOL)


def test_randomized_block_anova_by_hand(result):
    a = next(a for a in result["anovas"] if a["design"] == "randomized block")
    assert a["error"] is None
    y = np.array([PW["large"], PW["medium"], PW["small"]]).T  # subject × size (same for both mass sets)
    grand = y.mean()
    ss_size = 3 * ((y.mean(axis=0) - grand) ** 2).sum()
    ss_subj = 3 * ((y.mean(axis=1) - grand) ** 2).sum()
    ss_err = ((y - grand) ** 2).sum() - ss_size - ss_subj
    rows = {r["source"]: r for r in a["rows"]}
    assert rows["size"]["ss"] == pytest.approx(ss_size, rel=1e-9)
    assert rows["size"]["df"] == 2 and rows["size"]["df_error"] == 4
    assert rows["size"]["F"] == pytest.approx((ss_size / 2) / (ss_err / 4), rel=1e-9)
    assert rows["subject"]["F"] == pytest.approx((ss_subj / 2) / (ss_err / 4), rel=1e-9)
    assert any("Averaged" in n for n in a["notes"])  # two mass sets per subject × size
    assert "size" in a["apa"] and a["apa"]["size"].startswith("F(")


def test_summaries_have_the_documented_keys(result):
    assert result["summaries"]
    for row in result["summaries"]:
        assert list(row) == [
            "measure",
            "criterion",
            "m1_kg",
            "m2_kg",
            "mass_law",
            "size",
            "n",
            "mean",
            "sd",
            "n_censored",
        ]
    assert not any(r["measure"] == "weight_judgement" for r in result["summaries"])


def _fake_session(protocol_doc, answers_by_trial):
    trials, responses = [], {}
    conds = Protocol.model_validate(protocol_doc).conditions()
    for i, answers in enumerate(answers_by_trial):
        c = conds[i].to_dict()
        t = SimpleNamespace(
            id=i + 1, slot=i, attempt=1, condition=c, condition_key=c["key"], **{m: None for m in rec.METRIC_COLUMNS}
        )
        trials.append(t)
        responses[t.id] = [
            SimpleNamespace(
                kind=a["kind"],
                value=a.get("value", a.get("value_kg")),
                criterion=a.get("criterion"),
                reference_kg=a.get("reference_kg"),
                judgement=a.get("judgement"),
            )
            for a in answers
        ]
    return rec.SessionData(SimpleNamespace(subject_index=0), SimpleNamespace(code="S01"), trials, responses)


def _judge(marks):
    return [{"kind": "weight_judgement", "reference_kg": r, "judgement": j} for r, j in zip(REFS, marks)]


def test_censored_series_have_no_value_and_are_named():
    doc = tiny_protocol()
    data = _fake_session(doc, [_judge(["lighter"] * 10), _judge(["heavier"]), _judge(["lighter", "same"])])
    obs = [
        o
        for o in rec.session_observations("E", Protocol.model_validate(doc), data)
        if o["measure"] == "perceived_weight_kg"
    ]
    assert [(o["value"], o["criterion"], o["censored"]) for o in obs] == [
        (None, "censored_below", "below"),
        (None, "censored_above", "above"),
        (0.09, None, None),
    ]


def test_direct_estimate_wins_and_constant_stimuli_give_a_pse():
    doc = tiny_protocol()
    doc["instruments"]["weight_estimation"] = {
        "method": "constant_stimuli",
        "references_kg": [0.02, 0.04, 0.06, 0.08],
        "repeats": 4,
    }
    # Box heavier than 0.02 always, than 0.04 3/4, than 0.06 1/4, than 0.08 never: PSE 0.05 by symmetry.
    marks = {0.02: [1, 1, 1, 1], 0.04: [1, 1, 1, 0], 0.06: [1, 0, 0, 0], 0.08: [0, 0, 0, 0]}
    answers = [
        {"kind": "weight_judgement", "reference_kg": r, "judgement": "heavier" if h else "lighter"}
        for r, hs in marks.items()
        for h in hs
    ]
    data = _fake_session(doc, [answers, [{"kind": "weight_estimate", "value_kg": 0.03}]])
    obs = [
        o
        for o in rec.session_observations("E", Protocol.model_validate(doc), data)
        if o["measure"] == "perceived_weight_kg"
    ]
    assert obs[0]["value"] == 0.03 and obs[0]["trial"] == 2
    assert obs[1]["trial"] is None and obs[1]["criterion"] == "pse"
    assert obs[1]["value"] == pytest.approx(0.05, abs=1e-9)


def test_series_estimate_delegates_to_the_protocol_rule():
    refs = [0.10, 0.09, 0.08, 0.07]
    for n in range(1, 5):
        for marks in itertools.product(("lighter", "same", "heavier"), repeat=n):
            if any(m != "lighter" for m in marks[:-1]):
                continue
            outcome = series_outcome(refs, list(marks))
            if not outcome.done:
                with pytest.raises(ValueError):
                    series_estimate(refs, list(marks))
                continue
            est = series_estimate(refs, list(marks))
            assert (est.value_kg, est.censored) == (outcome.estimate_kg, outcome.censored)


def test_novel_control_comparison_tables_6_7(database, study):
    from app.protocols import get_preset
    from tests.exports.helpers import fabricate_study

    doc = get_preset("rahman2011-exp2").model_dump(mode="json")
    exp2 = fabricate_study(database, name="Novel", protocol=doc, n_subjects=3, metric_scale=0.5)
    with database.unit_of_work(write=False) as db:
        out = analyze(db, rec.resolve_experiment(db, exp2), compare_with=rec.resolve_experiment(db, study)).as_json()
    cmp = out["comparison"]
    assert cmp["error"] is None and cmp["experiment1"]["name"] == "Study" and cmp["experiment2"]["name"] == "Novel"
    assert cmp["pairs"] == [[[0.5, 0.03], "1.a"]]  # 2.a ends at (1.0, 0.03), not a set of Study
    rows = {r["size"]: r for r in cmp["tables"]["peak_load_force"]}
    large = rows["large"]
    assert large["mean1"] == pytest.approx(3.35, **TOL) and large["mean2"] == pytest.approx(3.35 / 2, **TOL)
    assert large["change_pct"] == pytest.approx(-50.0, **TOL) and large["n_paired"] == 3 and large["df"] == 2
    d = -0.5 * (3.25 + 0.1 * np.arange(3))
    assert large["t"] == pytest.approx(d.mean() / (d.std(ddof=1) / np.sqrt(3)), rel=1e-9)
    scores = out["criterion_scores"]
    assert {r["criterion"] for r in scores} == {
        "motion",
        "mobility",
        "stability",
        "safety",
        "naturalness",
        "ease_of_use",
    }
    motion = [r for r in scores if r["criterion"] == "motion" and r["mass_law"] == "1.a" and r["size"] == "large"][0]
    assert motion["mean"] == pytest.approx(np.mean([(i + 0) % 7 - 3 for i in range(3)]), **TOL)
