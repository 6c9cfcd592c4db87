"""Reproducible, counterbalanced session schedules built from a protocol and a seed."""

from __future__ import annotations

import hashlib
import json
from collections import Counter
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from app.protocols.designs import (
    latin_square_row,
    longest_run,
    run_limit_feasible,
    williams_rows,
    williams_square_row,
)
from app.protocols.errors import ScheduleError
from app.protocols.schema import Condition, Protocol, canonical_json

__all__ = [
    "SCHEDULE_VERSION",
    "REJECTION_ATTEMPTS",
    "ScheduleSlot",
    "Schedule",
    "derive_session_seed",
    "derive_trial_seed",
    "build_schedule",
    "build_session_schedule",
    "schedule_canonical_json",
    "schedule_sha256",
]

#: Bumped whenever the algorithm changes what a given (protocol, seed) yields.
SCHEDULE_VERSION = 1
#: Random orders drawn before the sequential sampler takes over (max_run_same_size).
REJECTION_ATTEMPTS = 1000

_SEED_LIMIT = 2**63
_MODEL = ConfigDict(extra="forbid", frozen=True)


def _hash_seed(parts: list[object]) -> int:
    # JSON of a list is unambiguous ("a|b" vs "a", "b|"...) and the same on every platform.
    text = json.dumps(parts, separators=(",", ":"), ensure_ascii=True)
    digest = hashlib.sha256(text.encode("ascii")).digest()
    return int.from_bytes(digest[:8], "big") >> 1  # 63 bits: fits a signed BIGINT


def derive_session_seed(experiment_seed: int, subject_code: str, subject_index: int | None = None) -> int:
    """Seed of one subject's session, stable across runs, processes and platforms.

    ``SHA-256`` of the JSON text ``["assistlab.session-seed.v1", experiment_seed,
    subject_code, subject_index]``; the first 8 bytes, big-endian, shifted right by one.
    The subject code is used exactly as given (case and spaces matter).

    Parameters
    ----------
    experiment_seed : int
        The protocol's ``order.seed``.
    subject_code : str
        The subject's code within the experiment.
    subject_index : int, optional
        The subject's 0-based enrolment index (``None`` and ``0`` give different seeds).

    Returns
    -------
    int
        ``0 <= seed < 2**63``.
    """
    if not isinstance(subject_code, str):
        raise TypeError("subject_code must be a str")
    return _hash_seed(["assistlab.session-seed.v1", int(experiment_seed), subject_code, subject_index])


def derive_trial_seed(session_seed: int, slot_index: int) -> int:
    """Seed of one trial (constant-stimuli order and the like).

    Parameters
    ----------
    session_seed : int
    slot_index : int
        The trial's 0-based slot in the schedule.

    Returns
    -------
    int
        ``0 <= seed < 2**63``, from ``SHA-256`` of
        ``["assistlab.trial-seed.v1", session_seed, slot_index]`` as above.
    """
    return _hash_seed(["assistlab.trial-seed.v1", int(session_seed), int(slot_index)])


class ScheduleSlot(BaseModel):
    """One trial of a session."""

    model_config = _MODEL

    index: int = Field(description="0-based position in the session")
    condition_key: str
    repetition: int = Field(description="0-based; the k-th time this condition comes up")
    block: int | None = Field(default=None, description="0-based block, method 'blocked' only")
    latin_row: int | None = Field(default=None, description="square row, latin designs only")
    trial_seed: int


class Schedule(BaseModel):
    """A session's order of trials."""

    model_config = _MODEL

    version: int = SCHEDULE_VERSION
    method: str
    block_by: Literal["size", "mass"] | None = None
    seed: int
    subject_index: int | None = None
    latin_row: int | None = None
    latin_rows: int | None = Field(default=None, description="rows in the square (a full set of subjects)")
    slots: tuple[ScheduleSlot, ...]

    @property
    def condition_keys(self) -> list[str]:
        """The condition keys in slot order."""
        return [s.condition_key for s in self.slots]

    def __len__(self) -> int:
        return len(self.slots)


def schedule_canonical_json(schedule: Schedule) -> str:
    """Canonical JSON of a schedule (sorted keys, compact).

    Parameters
    ----------
    schedule : Schedule

    Returns
    -------
    str
    """
    return canonical_json(schedule.model_dump(mode="json"))


def schedule_sha256(schedule: Schedule) -> str:
    """SHA-256 (hex) of :func:`schedule_canonical_json`.

    Parameters
    ----------
    schedule : Schedule

    Returns
    -------
    str
    """
    return hashlib.sha256(schedule_canonical_json(schedule).encode("utf-8")).hexdigest()


def build_session_schedule(protocol: Protocol, subject_code: str, subject_index: int | None = None) -> Schedule:
    """Schedule of one subject: :func:`build_schedule` with :func:`derive_session_seed`.

    Parameters
    ----------
    protocol : Protocol
    subject_code : str
    subject_index : int, optional
        Chooses the row of a Latin design; also enters the seed.

    Returns
    -------
    Schedule
    """
    seed = derive_session_seed(protocol.order.seed, subject_code, subject_index)
    return build_schedule(protocol, seed, subject_index=subject_index)


def build_schedule(protocol: Protocol, seed: int, *, subject_index: int | None = None) -> Schedule:
    """Order one session's trials.

    All randomness comes from ``numpy.random.Generator(numpy.random.PCG64(seed))``;
    the same protocol, seed and subject index always give the same schedule.

    - ``random``: a permutation of every condition × repetition. With
      ``max_run_same_size``: up to :data:`REJECTION_ATTEMPTS` permutations are drawn
      and the first that satisfies the limit is kept (uniform over the valid orders);
      if none does, a sequential sampler draws each next trial uniformly among those
      that keep the rest feasible.
    - ``blocked``: one block per box size (``block_by="size"``) or per mass condition
      (``"mass"``); the block order is a permutation, then each block's trials are
      permuted (same run-limit handling, across block boundaries too).
    - ``latin_square`` / ``balanced_latin_square``: row ``subject_index % rows`` of
      :func:`latin_square` / :func:`williams_square` (``rows`` is n, or 2n for a
      Williams design with odd n); a random row from the seed when ``subject_index``
      is ``None``; the row is repeated ``repetitions`` times.
    - ``fixed``: the protocol's condition order, repeated ``repetitions`` times.

    With an adaptive instrument each condition gets as many slots as its run can take
    at most (:attr:`Protocol.slots_per_condition`) in place of ``repetitions``; slot
    ``repetition`` k is the condition's k-th adaptive trial.

    An optimize protocol runs one box size after the other (``fixed``: in the
    protocol's order; ``random``: a permutation): per box size, ``budget`` search slots
    of ``optimize|size=<box>`` (``repetition`` = the proposal's index), then the
    confirmation block, ``confirmation.repetitions`` slots each of
    ``optimize-best|size=<box>`` and of the ``compare_with`` mass condition in a random
    order (blinded: both are a trial like any other on the tablet). ``block`` is the
    box size's position.

    Parameters
    ----------
    protocol : Protocol
    seed : int
        The session seed, ``0 <= seed < 2**63`` (see :func:`derive_session_seed`).
    subject_index : int, optional
        The subject's 0-based index; chooses the Latin row.

    Returns
    -------
    Schedule

    Raises
    ------
    ScheduleError
        The seed or subject index is out of range, or ``max_run_same_size`` cannot
        be met.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < _SEED_LIMIT:
        raise ScheduleError("seed must be an int with 0 <= seed < 2**63")
    seed = int(seed)
    if subject_index is not None and (isinstance(subject_index, bool) or subject_index < 0):
        raise ScheduleError("subject_index must be >= 0")
    rng = np.random.Generator(np.random.PCG64(seed))
    if protocol.optimize is not None:
        return _optimize_schedule(protocol, seed, subject_index, rng)
    conditions = protocol.conditions()
    n = len(conditions)
    reps = protocol.slots_per_condition  # repetitions, or an adaptive run's most trials
    order = protocol.order
    limit = order.max_run_same_size
    blocks: list[int] | None = None
    row: int | None = None
    n_rows: int | None = None

    if order.method == "fixed":
        sequence = list(range(n)) * reps
    elif order.method in ("latin_square", "balanced_latin_square"):
        latin = order.method == "latin_square"
        n_rows = n if latin else williams_rows(n)
        row = subject_index % n_rows if subject_index is not None else int(rng.integers(n_rows))
        sequence = (latin_square_row(n, row) if latin else williams_square_row(n, row)) * reps
    elif order.method == "random":
        groups = [[c.index for c in conditions for _ in range(reps)]]
        sequence = _order_groups(groups, conditions, limit, rng)
    else:  # blocked
        if order.block_by == "size":
            group_of = [c.index % len(protocol.box_sizes) for c in conditions]
        else:
            group_of = [c.index // len(protocol.box_sizes) for c in conditions]
        n_groups = max(group_of) + 1
        block_order = [int(g) for g in rng.permutation(n_groups)]
        groups = [[c.index for c in conditions if group_of[c.index] == g for _ in range(reps)] for g in block_order]
        sequence = _order_groups(groups, conditions, limit, rng)
        blocks = [b for b, group in enumerate(groups) for _ in group]

    if limit is not None:
        length, label, start = longest_run([conditions[i].size for i in sequence])
        if length > limit:  # the protocol validator should have refused this
            raise ScheduleError(
                f"max_run_same_size={limit} cannot be met: {length} trials with size {label!r} from slot {start}"
            )

    seen: Counter[int] = Counter()
    slots = []
    for index, ci in enumerate(sequence):
        slots.append(
            ScheduleSlot(
                index=index,
                condition_key=conditions[ci].key,
                repetition=seen[ci],
                block=blocks[index] if blocks is not None else None,
                latin_row=row,
                trial_seed=derive_trial_seed(seed, index),
            )
        )
        seen[ci] += 1
    return Schedule(
        method=order.method,
        block_by=order.block_by,
        seed=seed,
        subject_index=subject_index,
        latin_row=row,
        latin_rows=n_rows,
        slots=tuple(slots),
    )


def _order_groups(
    groups: list[list[int]],
    conditions: list[Condition],
    limit: int | None,
    rng: np.random.Generator,
) -> list[int]:
    """Permute each group (kept contiguous, in the given order) under the run limit."""

    def shuffled() -> list[int]:
        out: list[int] = []
        for group in groups:
            out.extend(group[int(i)] for i in rng.permutation(len(group)))
        return out

    if limit is None:
        return shuffled()
    size_of = [c.size for c in conditions]
    for _ in range(REJECTION_ATTEMPTS):
        candidate = shuffled()
        if longest_run([size_of[i] for i in candidate])[0] <= limit:
            return candidate
    return _sequential(groups, size_of, limit, rng)


def _sequential(groups: list[list[int]], size_of: list[str], limit: int, rng: np.random.Generator) -> list[int]:
    """Draw trial by trial, uniformly among those that leave the rest feasible."""
    out: list[int] = []
    last: str | None = None
    run = 0
    for group in groups:
        left = sorted(group)
        while left:
            counts = Counter(size_of[i] for i in left)
            allowed = []
            for pos, item in enumerate(left):
                size = size_of[item]
                new_run = run + 1 if size == last else 1
                if new_run > limit:
                    continue
                counts[size] -= 1
                ok = run_limit_feasible(counts, limit, last=size, run=new_run)
                counts[size] += 1
                if ok:
                    allowed.append(pos)
            if not allowed:
                raise ScheduleError(f"max_run_same_size={limit} cannot be met for this protocol")
            item = left.pop(allowed[int(rng.integers(len(allowed)))])
            run = run + 1 if size_of[item] == last else 1
            last = size_of[item]
            out.append(item)
    return out


def _optimize_schedule(protocol: Protocol, seed: int, subject_index: int | None, rng: np.random.Generator) -> Schedule:
    """Per box size: the search slots, then the blinded confirmation block."""
    spec = protocol.optimize
    assert spec is not None
    sizes = list(protocol.box_sizes)
    if protocol.order.method == "random":
        sizes = [sizes[int(i)] for i in rng.permutation(len(sizes))]
    fixed = protocol.compare_with
    assert fixed is not None
    reps = spec.confirmation.repetitions
    keys: list[tuple[str, int]] = []
    for block, box in enumerate(sizes):
        keys.extend((f"optimize|size={box.name}", block) for _ in range(spec.budget))
        arms = [f"optimize-best|size={box.name}"] * reps + [f"{fixed.key}|size={box.name}"] * reps
        keys.extend((arms[int(i)], block) for i in rng.permutation(len(arms)))
    seen: Counter[str] = Counter()
    slots = []
    for index, (key, block) in enumerate(keys):
        slots.append(
            ScheduleSlot(
                index=index,
                condition_key=key,
                repetition=seen[key],
                block=block,
                trial_seed=derive_trial_seed(seed, index),
            )
        )
        seen[key] += 1
    return Schedule(
        method=protocol.order.method,
        seed=seed,
        subject_index=subject_index,
        slots=tuple(slots),
    )
