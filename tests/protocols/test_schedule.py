"""Schedules: reproducible, uniform, counterbalanced, constrained, and hashed stably."""

from __future__ import annotations

import itertools
import subprocess
import sys
from collections import Counter

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError
from scipy.stats import chisquare

from app.protocols import (
    MAX_TRIALS,
    Protocol,
    ScheduleError,
    build_schedule,
    build_session_schedule,
    derive_session_seed,
    derive_trial_seed,
    get_preset,
    longest_run,
    schedule_canonical_json,
    schedule_sha256,
    williams_square,
)
from app.protocols import schedule as schedule_module

from .conftest import make_protocol

#: Golden values, computed once with SCHEDULE_VERSION 1. A change here means every
#: stored schedule would be rebuilt differently: bump SCHEDULE_VERSION on purpose.
GOLDEN_SESSION_SEED = 2422809438820321536  # derive_session_seed(20110101, "S01", 0)
GOLDEN_SESSION_SEED_NO_INDEX = 228929293601300162  # derive_session_seed(20110101, "S01")
GOLDEN_TRIAL_SEED = 7905671781537134175  # derive_trial_seed(1, 0)
GOLDEN_EXP1_SHA256 = "711de31c7beb8ebfa283cff3eddc0c3e7d7f2c2d16bfde059b218db0ea7fd82b"
GOLDEN_EXP1_FIRST = ["m1=1.0|m2=0.03|size=large", "m1=2.0|m2=0.03|size=small", "m1=2.0|m2=0.09|size=large"]
GOLDEN_EXP2_SHA256 = "6f4725f99a6e71e089db80018f61cd95dcd9460002d898da98ddefba0353e04b"

# Chi-square tests run over a fixed range of seeds, so they are deterministic; alpha
# 0.001 leaves room for a legitimate algorithm change to pass by chance only rarely.
ALPHA = 0.001


def sizes_of(protocol, schedule) -> list[str]:
    return [protocol.condition(k).size for k in schedule.condition_keys]


def assert_complete(protocol, schedule) -> None:
    expected = Counter({c.key: protocol.repetitions for c in protocol.conditions()})
    assert Counter(schedule.condition_keys) == expected
    assert [s.index for s in schedule.slots] == list(range(protocol.n_trials))
    seen: Counter = Counter()
    for slot in schedule.slots:
        assert slot.repetition == seen[slot.condition_key]
        seen[slot.condition_key] += 1


# --- seeds and goldens ------------------------------------------------------------


def test_derive_session_seed_golden():
    assert derive_session_seed(20110101, "S01", 0) == GOLDEN_SESSION_SEED
    assert derive_session_seed(20110101, "S01") == GOLDEN_SESSION_SEED_NO_INDEX
    assert derive_trial_seed(1, 0) == GOLDEN_TRIAL_SEED


def test_derive_session_seed_distinguishes_inputs():
    seeds = {
        derive_session_seed(1, "S01", 0),
        derive_session_seed(1, "S01", None),
        derive_session_seed(1, "S01", 1),
        derive_session_seed(1, "s01", 0),
        derive_session_seed(2, "S01", 0),
        derive_session_seed(1, "S0", 10),
    }
    assert len(seeds) == 6
    assert all(0 <= s < 2**63 for s in seeds)


def test_seed_and_hash_stable_across_processes():
    code = (
        "from app.protocols import *;"
        "p=get_preset('rahman2011-exp1', seed=20110101);"
        "print(derive_session_seed(20110101,'S01',0), schedule_sha256(build_session_schedule(p,'S01',0)))"
    )
    for hash_seed in ("0", "12345"):
        out = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, check=True, env={"PYTHONHASHSEED": hash_seed}
        ).stdout.split()
        assert out == [str(GOLDEN_SESSION_SEED), GOLDEN_EXP1_SHA256]


def test_schedule_hash_golden():
    p1 = get_preset("rahman2011-exp1", seed=20110101)
    s1 = build_session_schedule(p1, "S01", 0)
    assert s1.seed == GOLDEN_SESSION_SEED
    assert s1.condition_keys[:3] == GOLDEN_EXP1_FIRST
    assert schedule_sha256(s1) == GOLDEN_EXP1_SHA256
    p2 = get_preset("rahman2011-exp2", seed=20110101)
    assert schedule_sha256(build_session_schedule(p2, "S02", 1)) == GOLDEN_EXP2_SHA256


def test_canonical_json_is_sorted_and_complete():
    s = build_schedule(make_protocol(), 3)
    text = schedule_canonical_json(s)
    assert text.startswith('{"block_by":null,"latin_row":null')
    assert '"trial_seed":' in text and " " not in text


@pytest.mark.parametrize("seed", [-1, 2**63, True, 1.5])
def test_bad_seed_rejected(seed):
    with pytest.raises(ScheduleError, match="seed must be"):
        build_schedule(make_protocol(), seed)


# --- random -----------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(min_value=0, max_value=2**63 - 1), reps=st.integers(min_value=1, max_value=3))
def test_random_same_seed_same_order(seed, reps):
    p = make_protocol(masses=3, sizes=3, repetitions=reps)
    a, b = build_schedule(p, seed), build_schedule(p, seed)
    assert a == b and schedule_sha256(a) == schedule_sha256(b)
    assert_complete(p, a)
    assert [s.trial_seed for s in a.slots] == [derive_trial_seed(seed, i) for i in range(len(a))]


def test_random_orders_differ_between_seeds():
    p = get_preset("rahman2011-exp1")
    orders = {tuple(build_schedule(p, seed).condition_keys) for seed in range(50)}
    assert len(orders) == 50


def test_random_permutations_uniform_small_n():
    p = make_protocol(masses=1, sizes=3)
    counts = Counter(tuple(build_schedule(p, seed).condition_keys) for seed in range(6000))
    assert len(counts) == 6
    assert chisquare(list(counts.values())).pvalue > ALPHA


def test_random_position_uniform_exp1():
    p = get_preset("rahman2011-exp1")
    target = p.conditions()[0].key
    positions = Counter(build_schedule(p, seed).condition_keys.index(target) for seed in range(3600))
    observed = [positions.get(i, 0) for i in range(36)]
    assert chisquare(observed).pvalue > ALPHA


# --- run-length constraint ----------------------------------------------------------


def test_run_limit_one_on_exp1_uses_the_sequential_sampler(monkeypatch):
    base = get_preset("rahman2011-exp1").model_dump()
    base["order"] = {"method": "random", "max_run_same_size": 1}
    p = Protocol.model_validate(base)
    calls = []
    sequential = schedule_module._sequential
    monkeypatch.setattr(schedule_module, "_sequential", lambda *a: calls.append(1) or sequential(*a))
    for seed in range(5):
        s = build_schedule(p, seed)
        assert_complete(p, s)
        assert longest_run(sizes_of(p, s))[0] == 1
    assert calls  # 1000 random orders rarely avoid every repeated size; the fallback ran
    assert build_schedule(p, 3) == build_schedule(p, 3)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    masses=st.integers(min_value=1, max_value=4),
    sizes=st.integers(min_value=1, max_value=4),
    reps=st.integers(min_value=1, max_value=3),
    limit=st.integers(min_value=1, max_value=3),
    method=st.sampled_from(["random", "blocked:size", "blocked:mass"]),
    seed=st.integers(min_value=0, max_value=2**32),
)
def test_run_limit_honoured_or_refused(masses, sizes, reps, limit, method, seed):
    order = {"method": method.split(":")[0], "max_run_same_size": limit}
    if ":" in method:
        order["block_by"] = method.split(":")[1]
    try:
        p = make_protocol(masses=masses, sizes=sizes, repetitions=reps, order=order)
    except ValidationError as exc:
        assert "max_run_same_size" in str(exc)
        return
    s = build_schedule(p, seed)
    assert_complete(p, s)
    assert longest_run(sizes_of(p, s))[0] <= limit


def test_run_limit_refused_when_impossible():
    with pytest.raises(ValidationError, match="max_run_same_size=1 cannot be met"):
        make_protocol(masses=3, sizes=2, order={"method": "blocked", "block_by": "size", "max_run_same_size": 1})


# --- blocked ------------------------------------------------------------------------


@settings(max_examples=30, deadline=None)
@given(
    by=st.sampled_from(["size", "mass"]),
    seed=st.integers(min_value=0, max_value=2**40),
    reps=st.integers(min_value=1, max_value=2),
)
def test_blocked_blocks_contiguous(by, seed, reps):
    p = make_protocol(masses=3, sizes=3, repetitions=reps, order={"method": "blocked", "block_by": by})
    s = build_schedule(p, seed)
    assert_complete(p, s)

    def factor(key):
        c = p.condition(key)
        return c.size if by == "size" else c.mass_name

    runs = [(k, len(list(g))) for k, g in itertools.groupby(factor(key) for key in s.condition_keys)]
    assert len(runs) == 3 and all(n == 3 * reps for _, n in runs)
    assert [slot.block for slot in s.slots] == [b for b in range(3) for _ in range(3 * reps)]


def test_blocked_block_order_varies_with_seed():
    p = make_protocol(masses=2, sizes=3, order={"method": "blocked", "block_by": "size"})
    firsts = {p.condition(build_schedule(p, seed).condition_keys[0]).size for seed in range(60)}
    assert firsts == {"box0", "box1", "box2"}


# --- latin designs and fixed ---------------------------------------------------------


@settings(max_examples=20, deadline=None)
@given(masses=st.integers(min_value=1, max_value=3), sizes=st.integers(min_value=1, max_value=3))
def test_latin_square_full_set_of_subjects(masses, sizes):
    p = make_protocol(masses=masses, sizes=sizes, order={"method": "latin_square"})
    n = masses * sizes
    schedules = [build_schedule(p, derive_session_seed(1, f"S{i}", i), subject_index=i) for i in range(n)]
    assert [s.latin_row for s in schedules] == list(range(n))
    for pos in range(n):
        assert sorted(s.condition_keys[pos] for s in schedules) == sorted(c.key for c in p.conditions())
    # the row wraps around: subject n gets row 0 again
    assert build_schedule(p, 5, subject_index=n).condition_keys == schedules[0].condition_keys


@settings(max_examples=20, deadline=None)
@given(masses=st.integers(min_value=1, max_value=3), sizes=st.integers(min_value=1, max_value=4))
def test_balanced_latin_square_full_set_of_subjects(masses, sizes):
    p = make_protocol(masses=masses, sizes=sizes, order={"method": "balanced_latin_square"})
    n = masses * sizes
    rows = len(williams_square(n))
    copies = rows // n
    schedules = [build_schedule(p, i, subject_index=i) for i in range(rows)]
    assert all(s.latin_rows == rows for s in schedules)
    for pos in range(n):
        assert Counter(s.condition_keys[pos] for s in schedules) == {c.key: copies for c in p.conditions()}
    pairs = Counter((a, b) for s in schedules for a, b in zip(s.condition_keys, s.condition_keys[1:]))
    keys = [c.key for c in p.conditions()]
    assert pairs == {(a, b): copies for a in keys for b in keys if a != b}


def test_latin_row_from_seed_when_no_subject_index():
    p = make_protocol(masses=2, sizes=3, repetitions=2, order={"method": "latin_square"})
    s = build_schedule(p, 77)
    assert s.latin_row is not None and s == build_schedule(p, 77)
    assert s.condition_keys[:6] == s.condition_keys[6:]  # repetitions repeat the row
    assert {build_schedule(p, seed).latin_row for seed in range(60)} == set(range(6))


def test_fixed_order():
    p = make_protocol(masses=2, sizes=2, repetitions=2, order={"method": "fixed"})
    keys = [c.key for c in p.conditions()]
    s = build_schedule(p, 1)
    assert s.condition_keys == keys + keys
    assert [slot.repetition for slot in s.slots] == [0, 0, 0, 0, 1, 1, 1, 1]
    assert build_schedule(p, 2).condition_keys == s.condition_keys


def test_session_size_is_bounded():
    with pytest.raises(ValidationError, match=f"must be <= {MAX_TRIALS} trials"):
        make_protocol(masses=20, sizes=10, repetitions=11)
