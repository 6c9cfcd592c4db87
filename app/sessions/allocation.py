"""Counterbalancing rows over real subjects: which Latin / Williams row the next enrolment takes.

Only person sessions that are not pilots hold a row. A row is held by each of its
sessions that was not abandoned; the next enrolment takes the row held least often, the
lowest such row first. So the rows fill in order, an abandoned session's row goes to the
next enrolment (a refill) before a new cycle starts, and a complete design ends with
every row held once per cycle. Dry runs and pilots neither take a row nor shift one.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

from app.protocols import Protocol, williams_rows

COUNTERBALANCED = ("latin_square", "balanced_latin_square")


def n_rows(protocol: Protocol) -> int | None:
    """Rows of the protocol's square (n, or 2n for a Williams design with odd n); None without one."""
    if protocol.order.method not in COUNTERBALANCED:
        return None
    n = len(protocol.conditions())
    return n if protocol.order.method == "latin_square" else williams_rows(n)


def holds_row(operator: str, pilot: bool) -> bool:
    """Whether a session of this kind takes a row: a person's, not a pilot."""
    return operator == "person" and not pilot


def next_row(rows: int, held: Iterable[tuple[int, str]]) -> int:
    """The row the next enrolment takes, from ``(row, status)`` of the sessions holding one."""
    counts = [0] * rows
    for row, status in held:
        if status != "abandoned" and 0 <= row < rows:
            counts[row] += 1
    least = min(counts)
    return counts.index(least)


@dataclass
class RowHolder:
    session_id: int
    subject_code: str
    status: str
    refill: bool = False  # took the row after an abandoned session of it


@dataclass
class RowAllocation:
    row: int
    holders: list[RowHolder] = field(default_factory=list)

    @property
    def held(self) -> int:
        return sum(1 for h in self.holders if h.status != "abandoned")

    @property
    def refilled(self) -> bool:
        return any(h.refill for h in self.holders)

    def state(self, cycle: int) -> str:
        """``open`` (not held in this cycle), ``refilled`` (held after a dropout) or ``filled``."""
        if self.held < cycle:
            return "open"
        return "refilled" if self.refilled else "filled"


@dataclass
class Allocation:
    """The experiment's rows: who holds each, which are open in the current cycle."""

    n_rows: int
    rows: list[RowAllocation]
    pilots: int
    virtual: int

    @property
    def cycle(self) -> int:
        """The cycle being filled (1-based): every row is held at least cycle − 1 times."""
        return min(r.held for r in self.rows) + 1

    @property
    def filled(self) -> int:
        """Rows held in the current cycle."""
        return sum(1 for r in self.rows if r.held >= self.cycle)

    @property
    def open_rows(self) -> list[int]:
        return [r.row for r in self.rows if r.held < self.cycle]

    @property
    def refilled(self) -> int:
        return sum(1 for r in self.rows if r.refilled)

    @property
    def next_row(self) -> int:
        return self.open_rows[0]


def allocation(rows: int, sessions: Iterable[tuple[int, str, str, bool, int | None, str]]) -> Allocation:
    """The allocation from ``(session id, subject code, operator, pilot, row, status)`` in enrolment order."""
    table = [RowAllocation(r) for r in range(rows)]
    pilots = virtual = 0
    for session_id, code, operator, pilot, row, status in sessions:
        if pilot:
            pilots += 1
        elif operator != "person":
            virtual += 1
        if row is None or not 0 <= row < rows:
            continue
        holders = table[row].holders
        refill = bool(holders) and holders[-1].status == "abandoned"
        holders.append(RowHolder(session_id, code, status, refill))
    return Allocation(rows, table, pilots, virtual)
