"""Typed errors of the protocols package, so services can map them to responses."""

from __future__ import annotations

__all__ = ["ProtocolError", "UnknownPreset", "ScheduleError", "AnswerRejected"]


class ProtocolError(Exception):
    """Base class of the errors raised by :mod:`app.protocols` (not pydantic's)."""


class UnknownPreset(ProtocolError, KeyError):
    """No preset has this name.

    Parameters
    ----------
    name : str
        The name asked for.
    available : tuple of str
        The names that exist.
    """

    def __init__(self, name: str, available: tuple[str, ...] = ()) -> None:
        self.name = name
        self.available = tuple(available)
        super().__init__(name)

    def __str__(self) -> str:  # KeyError would print the repr of the key only
        known = ", ".join(self.available) or "none"
        return f"unknown preset {self.name!r} (known: {known})"


class ScheduleError(ProtocolError, ValueError):
    """A schedule cannot be built (bad seed or an unsatisfiable constraint)."""


class AnswerRejected(ProtocolError, ValueError):
    """An answer does not fit the trial's current prompt.

    Parameters
    ----------
    field : str
        The answer's field at fault (``"kind"``, ``"value"``, ``"criterion"``,
        ``"reference_kg"``, ``"judgement"``, ``"value_kg"``...).
    rule : str
        The rule it breaks, in words (``"must be between -2 and 2"``).
    """

    def __init__(self, field: str, rule: str) -> None:
        self.field = field
        self.rule = rule
        super().__init__(f"{field}: {rule}")
