"""Counterbalancing designs (Latin squares) and the run-length feasibility rule."""

from __future__ import annotations

from collections import Counter
from collections.abc import Hashable, Mapping, Sequence

__all__ = [
    "latin_square",
    "latin_square_row",
    "williams_square",
    "williams_square_row",
    "williams_rows",
    "longest_run",
    "run_limit_feasible",
]


def latin_square(n: int) -> list[list[int]]:
    """Cyclic Latin square of order ``n``.

    Parameters
    ----------
    n : int
        Number of conditions, ``n >= 1``.

    Returns
    -------
    list of list of int
        ``n`` rows; row ``r`` is ``[(r + c) % n for c in range(n)]``, so every condition
        appears once in every row and once in every column (position).
    """
    if n < 1:
        raise ValueError("n must be >= 1")
    return [[(r + c) % n for c in range(n)] for r in range(n)]


def latin_square_row(n: int, row: int) -> list[int]:
    """Row ``row`` of :func:`latin_square` without building the square.

    Parameters
    ----------
    n : int
    row : int
        ``0 <= row < n``.

    Returns
    -------
    list of int
    """
    if not 0 <= row < n:
        raise ValueError("row must be in 0..n-1")
    return [(row + c) % n for c in range(n)]


def williams_rows(n: int) -> int:
    """Rows of :func:`williams_square`: ``n`` for even ``n`` (and 1), ``2n`` for odd ``n``.

    Parameters
    ----------
    n : int

    Returns
    -------
    int
    """
    return n if n % 2 == 0 or n == 1 else 2 * n


def williams_square_row(n: int, row: int) -> list[int]:
    """Row ``row`` of :func:`williams_square` without building the square.

    Parameters
    ----------
    n : int
    row : int
        ``0 <= row < williams_rows(n)``.

    Returns
    -------
    list of int
    """
    if not 0 <= row < williams_rows(n):
        raise ValueError("row must be in 0..williams_rows(n)-1")
    base = [(v + row % n) % n for v in _williams_first_row(n)]
    return base if row < n else base[::-1]


def _williams_first_row(n: int) -> list[int]:
    # 0, 1, n-1, 2, n-2, ...
    first = [0]
    low, high = 1, n - 1
    take_low = True
    while len(first) < n:
        if take_low:
            first.append(low)
            low += 1
        else:
            first.append(high)
            high -= 1
        take_low = not take_low
    return first


def williams_square(n: int) -> list[list[int]]:
    """Williams (balanced Latin square) design of order ``n``.

    The first row is ``0, 1, n-1, 2, n-2, ...``; row ``r`` adds ``r`` modulo ``n``.
    For even ``n`` these ``n`` rows are returned: each condition once per position and
    each ordered pair of different conditions adjacent exactly once. For odd ``n`` no
    such ``n``-row square exists; the ``n`` rows are followed by their reverses
    (``2n`` rows): each condition twice per position and each ordered pair adjacent
    exactly twice.

    Parameters
    ----------
    n : int
        Number of conditions, ``n >= 1``.

    Returns
    -------
    list of list of int
        ``n`` rows (even ``n``) or ``2n`` rows (odd ``n``) of length ``n``.
    """
    if n < 1:
        raise ValueError("n must be >= 1")
    first = _williams_first_row(n)
    rows = [[(v + r) % n for v in first] for r in range(n)]
    if n % 2 == 1 and n > 1:
        rows += [list(reversed(row)) for row in rows]
    return rows


def longest_run(labels: Sequence[Hashable]) -> tuple[int, Hashable | None, int]:
    """Longest run of equal consecutive labels.

    Parameters
    ----------
    labels : sequence of hashable

    Returns
    -------
    tuple
        ``(length, label, start)`` of the first longest run; ``(0, None, 0)`` if empty.
    """
    best, best_label, best_start = 0, None, 0
    run, start = 0, 0
    for i, label in enumerate(labels):
        if i > 0 and label == labels[i - 1]:
            run += 1
        else:
            run, start = 1, i
        if run > best:
            best, best_label, best_start = run, label, start
    return best, best_label, best_start


def run_limit_feasible(
    counts: Mapping[Hashable, int],
    limit: int,
    *,
    last: Hashable | None = None,
    run: int = 0,
) -> bool:
    """Can items with these label counts be ordered with no run longer than ``limit``?

    The rule: for every label ``x`` with ``c_x`` items left (plus the ``run`` already
    placed if ``x`` is the label just placed), ``c_x (+ run) <= limit * (others + 1)``,
    where ``others`` is the number of remaining items with another label. The other
    items cut the sequence into at most ``others + 1`` gaps of at most ``limit`` each.
    The condition is necessary and sufficient (checked against brute force in the
    tests).

    Parameters
    ----------
    counts : mapping of label to int
        Items left to place, by label.
    limit : int
        Longest allowed run, ``>= 1``.
    last : hashable, optional
        Label of the item placed just before, if any.
    run : int
        Length of the run of ``last`` that ends the prefix already placed.

    Returns
    -------
    bool
    """
    counts = Counter({k: v for k, v in counts.items() if v > 0})
    total = sum(counts.values())
    labels = set(counts) | ({last} if last is not None and run > 0 else set())
    for label in labels:
        own = counts.get(label, 0) + (run if label == last else 0)
        others = total - counts.get(label, 0)
        if own > limit * (others + 1):
            return False
    return True
