"""Latin squares, Williams designs and the run-length feasibility rule."""

from __future__ import annotations

import itertools
from collections import Counter

from hypothesis import given, settings
from hypothesis import strategies as st

from app.protocols import (
    latin_square,
    latin_square_row,
    longest_run,
    run_limit_feasible,
    williams_rows,
    williams_square,
    williams_square_row,
)


def neighbour_pairs(rows: list[list[int]]) -> Counter:
    return Counter((a, b) for row in rows for a, b in zip(row, row[1:]))


@settings(deadline=None)
@given(st.integers(min_value=1, max_value=40))
def test_latin_square_rows_and_positions(n):
    square = latin_square(n)
    assert len(square) == n
    for row in square:
        assert sorted(row) == list(range(n))
    for pos in range(n):
        assert sorted(row[pos] for row in square) == list(range(n))


def test_williams_first_row_even_and_odd():
    assert williams_square(4)[0] == [0, 1, 3, 2]
    assert williams_square(6)[0] == [0, 1, 5, 2, 4, 3]
    sq3 = williams_square(3)
    assert sq3[:3] == [[0, 1, 2], [1, 2, 0], [2, 0, 1]]
    assert sq3[3:] == [[2, 1, 0], [0, 2, 1], [1, 0, 2]]


@settings(max_examples=60, deadline=None)
@given(st.integers(min_value=2, max_value=36))
def test_williams_square_is_balanced(n):
    square = williams_square(n)
    # Even n: n rows, each condition once per position, each ordered pair adjacent
    # exactly once. Odd n: the doubled square (2n rows), twice and exactly twice; the
    # n-row half alone is not balanced (n(n-1) ordered pairs share n(n-1) slots unevenly).
    copies = 1 if n % 2 == 0 else 2
    assert len(square) == copies * n
    for row in square:
        assert sorted(row) == list(range(n))
    for pos in range(n):
        assert Counter(row[pos] for row in square) == {c: copies for c in range(n)}
    pairs = neighbour_pairs(square)
    assert pairs == {(a, b): copies for a in range(n) for b in range(n) if a != b}


@settings(deadline=None)
@given(st.sampled_from([3, 5, 7, 9, 11]))
def test_odd_half_square_balances_unordered_pairs_only(n):
    pairs = neighbour_pairs(williams_square(n)[:n])
    for a, b in itertools.combinations(range(n), 2):
        assert pairs[(a, b)] + pairs[(b, a)] == 2
    assert any(pairs[(a, b)] != 1 for a in range(n) for b in range(n) if a != b)


def test_williams_trivial_orders():
    assert williams_square(1) == [[0]]
    assert williams_square(2) == [[0, 1], [1, 0]]


def test_longest_run():
    assert longest_run([]) == (0, None, 0)
    assert longest_run(list("aabbba")) == (3, "b", 2)


def brute_force_feasible(counts: dict[str, int], limit: int, last: str | None, run: int) -> bool:
    items = [k for k, v in counts.items() for _ in range(v)]
    prefix = [last] * run if last is not None else []
    for perm in set(itertools.permutations(items)):
        if longest_run(prefix + list(perm))[0] <= limit:
            return True
    return not items and (not prefix or run <= limit)


@settings(max_examples=150, deadline=None)
@given(
    counts=st.lists(st.integers(min_value=0, max_value=3), min_size=1, max_size=3),
    limit=st.integers(min_value=1, max_value=3),
    last=st.sampled_from([None, 0, 1, 2]),
    run=st.integers(min_value=1, max_value=3),
)
def test_feasibility_rule_matches_brute_force(counts, limit, last, run):
    labels = {f"s{i}": c for i, c in enumerate(counts)}
    last_label = None if last is None else f"s{last}"
    run = min(run, limit) if last is not None else 0
    expected = brute_force_feasible(labels, limit, last_label, run)
    assert run_limit_feasible(labels, limit, last=last_label, run=run) == expected


@settings(deadline=None)
@given(st.integers(min_value=1, max_value=25))
def test_single_rows_match_the_squares(n):
    assert [latin_square_row(n, r) for r in range(n)] == latin_square(n)
    assert williams_rows(n) == len(williams_square(n))
    assert [williams_square_row(n, r) for r in range(williams_rows(n))] == williams_square(n)
