"""The report's psychometric row from adaptive tracks: pooled fit, reversal estimate, statuses."""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.analysis import PSYCHOMETRIC_ROW_KEYS, fit_psychometric, pool_trials, psychometric_row, track_reversals
from app.procedures import replay
from app.protocols import adaptive_run, get_preset
from sim_backend.observer import PsychometricObserver

PRESET = get_preset("weight-jnd-staircase")
KEY = PRESET.conditions()[0].key


def preset_run(seed: int, pse: float = 0.03):
    observer = PsychometricObserver(pse=pse, weber=0.1, lapse=0.02, order_bias=0.2, seed=seed)
    state = replay(PRESET.instruments.staircase.procedure_params(), seed, [])
    while not state.finished:
        state = state.answer(observer.answer(state.next_trial()))
    return state


def tracks_of(records):
    out: dict[str, list] = {}
    for r in records:
        out.setdefault(r.trial.track, []).append((r.trial.level, r.heavier))
    return out


def test_row_has_the_report_keys_and_is_json():
    state = preset_run(1)
    row = psychometric_row("S01", KEY, "staircase", tracks_of(state.records), reversal_pair=("p25", "p75"))
    assert tuple(row) == PSYCHOMETRIC_ROW_KEYS
    assert row["subject"] == "S01" and row["condition"] == KEY and row["method"] == "staircase"
    assert row["status"] == "ok" and row["n_trials"] == state.n_trials
    assert row["tracks"] == {name: t.n_trials for name, t in state.tracks.items()}
    assert row["pse_ci"][0] < row["pse"] < row["pse_ci"][1]
    assert row["weber"] == pytest.approx(row["jnd"] / row["pse"])
    json.dumps(row)


def test_pooled_fit_is_fit_psychometric_over_every_trial():
    state = preset_run(2)
    row = psychometric_row("S02", KEY, "staircase", tracks_of(state.records))
    fit = fit_psychometric(*pool_trials(*state.levels_and_answers()), n_boot=0)
    assert (row["pse"], row["jnd"], row["lapse"], row["status"]) == (fit.pse, fit.jnd, fit.lapse, fit.status)
    assert row["pse_reversals"] is None  # no pair named


def test_reversals_from_levels_are_the_procedures_own():
    # The preset's tracks never start on a bound, where the two could differ; the level
    # after the last answer shows the reversal that answer made (it stopped the track).
    for seed in range(5):
        state = preset_run(seed)
        for name, summary in state.tracks.items():
            levels = [r.trial.level for r in state.records if r.trial.track == name]
            assert track_reversals([*levels, summary.level]) == pytest.approx(list(summary.reversals), rel=1e-12)
            assert track_reversals(levels) == pytest.approx(list(summary.reversals[:-1]), rel=1e-12)


def test_reversal_estimate_is_the_procedures_pse_and_jnd():
    state = preset_run(3)
    tracks = tracks_of(state.records)
    expected = state.pse_jnd("p25", "p75")
    given = psychometric_row("S", KEY, "staircase", tracks, reversal_pair=("p25", "p75"), thresholds=state.threshold)
    final = {name: t.level for name, t in state.tracks.items()}
    derived = psychometric_row(
        "S",
        KEY,
        "staircase",
        tracks,
        reversal_pair=("p25", "p75"),
        final_levels=final,
        threshold_reversals=8,
        scale="log",
    )
    for row in (given, derived):
        assert (row["pse_reversals"], row["jnd_reversals"]) == pytest.approx(expected, rel=1e-12)
        assert row["weber_reversals"] == pytest.approx(expected[1] / expected[0])


def test_both_estimates_recover_the_virtual_observer():
    # 20 virtual subjects (PSE 0.03 kg, JND 0.003 kg): the pooled and the reversal PSE
    # each lie within 0.5 JND of the observer's in at least 14 of 20 (docs: 83-86 %).
    pooled, reversal = 0, 0
    for seed in range(20):
        state = preset_run(100 + seed)
        row = psychometric_row(
            "S", KEY, "staircase", tracks_of(state.records), reversal_pair=("p25", "p75"), thresholds=state.threshold
        )
        pooled += abs(row["pse"] - 0.03) <= 0.0015
        reversal += abs(row["pse_reversals"] - 0.03) <= 0.0015
    assert pooled >= 14 and reversal >= 14


def test_a_run_through_the_protocol_gives_the_same_row():
    observer = PsychometricObserver(pse=0.03, weber=0.1, lapse=0.02, seed=9)
    trials: list[list[dict]] = []
    run = adaptive_run(PRESET, KEY, session_seed=4, trials=trials)
    while not run.finished:
        t = run.next
        answer = observer.answer(type("T", (), {"level": t.level_kg, "interval": t.interval}))
        trials.append([{"kind": "interval_judgement", "heavier": answer}])
        run = adaptive_run(PRESET, KEY, session_seed=4, trials=trials)
    row = psychometric_row(
        "V1", KEY, "staircase", tracks_of(run.records), reversal_pair=("p25", "p75"), thresholds=run.state.threshold
    )
    assert row["status"] == "ok" and row["pse_reversals"] is not None


def test_sparse_and_degenerate_tracks_get_a_status():
    assert psychometric_row("S", "c", "quest", {"main": []})["status"] == "no_data"
    one_level = psychometric_row("S", "c", "quest", {"main": [(0.02, True), (0.02, False)]})
    assert one_level["status"] == "no_data" and one_level["pse"] is None
    flat = psychometric_row(
        "S", "c", "quest", {"main": [(v, i % 2 == 0) for i, v in enumerate(np.repeat([0.01, 0.02, 0.03], 10))]}
    )
    assert flat["status"] == "flat" and flat["pse"] is None and flat["notes"]
    short = psychometric_row(
        "S",
        "c",
        "staircase",
        {"a": [(0.02, True), (0.01, False)], "b": [(0.03, True), (0.02, False)]},
        reversal_pair=("a", "b"),
    )
    assert short["pse_reversals"] is None and any("too few reversals" in n for n in short["notes"])
    same = psychometric_row("S", "c", "method_of_limits", {"main": [(0.02, None), (0.01, False), (0.03, True)]})
    assert same["n_trials"] == 3


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="reversal_pair"):
        psychometric_row("S", "c", "staircase", {"a": []}, reversal_pair=("a", "b"))
    with pytest.raises(ValueError, match="scale"):
        psychometric_row("S", "c", "staircase", {"a": []}, scale="ln")
