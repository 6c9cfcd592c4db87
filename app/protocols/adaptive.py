"""Adaptive trials of a protocol: each condition's run replayed from its earlier answers.

A protocol with an adaptive instrument (``staircase``, ``quest``, ``method_of_limits``)
runs one :mod:`app.procedures` procedure per condition. The procedure's seed comes
from the session seed and the condition key (:func:`derive_adaptive_seed`); its
answers are the judgements of the condition's earlier completed trials, in slot order.
:func:`adaptive_run` replays them and says what the next trial presents
(:class:`AdaptiveStimulus`), or that the condition's run is finished.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from app.procedures import ProcedureError, Record, State, replay
from app.protocols.errors import ProtocolError
from app.protocols.schedule import _hash_seed
from app.protocols.schema import ConstantMass, ExponentialMass, MassCondition, Protocol

__all__ = [
    "AdaptiveStimulus",
    "AdaptiveRun",
    "derive_adaptive_seed",
    "adaptive_run",
    "procedure_answer",
    "comparison_mass",
    "rendered_lifts",
]

_STIMULUS_KEYS = (
    "condition_key",
    "method",
    "comparison",
    "index",
    "track",
    "level_kg",
    "interval",
    "reference_label",
    "series",
)


def derive_adaptive_seed(session_seed: int, condition_key: str) -> int:
    """Seed of one condition's adaptive run within a session.

    ``SHA-256`` of the JSON text ``["assistlab.adaptive-seed.v1", session_seed,
    condition_key]``, first 8 bytes big-endian shifted right by one (the recipe of
    :func:`app.protocols.derive_trial_seed`). It does not depend on the slot or the
    attempt, so a re-run trial presents the same level in the same order.

    Parameters
    ----------
    session_seed : int
    condition_key : str

    Returns
    -------
    int
        ``0 <= seed < 2**63``.
    """
    if not isinstance(condition_key, str):
        raise TypeError("condition_key must be a str")
    return _hash_seed(["assistlab.adaptive-seed.v1", int(session_seed), condition_key])


@dataclass(frozen=True)
class AdaptiveStimulus:
    """What one adaptive trial presents; the server stores it on the trial (``to_dict``).

    Attributes
    ----------
    condition_key : str
    method : {"staircase", "quest", "method_of_limits"}
    comparison : {"reference", "rendered"}
    index : int
        0-based number of this trial within its condition's run (the slot's
        ``repetition``).
    track : str
        The staircase track (``"main"`` for QUEST+ and the method of limits).
    level_kg : float
        The comparison: the reference weight to hand over, or the m2 of the rendered
        comparison lift.
    interval : {1, 2} or None
        Rendered comparisons: the lift (1 = first, 2 = second) that renders the
        comparison; the other renders the standard. None for reference weights.
    reference_label : str or None
        The label the subject sees on the reference weight (reference comparisons).
    series : int or None
        The method of limits' 0-based series.
    """

    condition_key: str
    method: Literal["staircase", "quest", "method_of_limits"]
    comparison: Literal["reference", "rendered"]
    index: int
    track: str
    level_kg: float
    interval: int | None = None
    reference_label: str | None = None
    series: int | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form, for the trial's stored stimulus.

        Returns
        -------
        dict
        """
        return {key: getattr(self, key) for key in _STIMULUS_KEYS}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | AdaptiveStimulus) -> AdaptiveStimulus:
        """Read a stored stimulus back.

        Parameters
        ----------
        data : mapping or AdaptiveStimulus

        Returns
        -------
        AdaptiveStimulus

        Raises
        ------
        ProtocolError
            A key is missing.
        """
        if isinstance(data, AdaptiveStimulus):
            return data
        missing = [k for k in _STIMULUS_KEYS if k not in data]
        if missing:
            raise ProtocolError(f"adaptive stimulus lacks {', '.join(missing)}")
        return cls(
            condition_key=str(data["condition_key"]),
            method=data["method"],
            comparison=data["comparison"],
            index=int(data["index"]),
            track=str(data["track"]),
            level_kg=float(data["level_kg"]),
            interval=None if data["interval"] is None else int(data["interval"]),
            reference_label=data["reference_label"],
            series=None if data["series"] is None else int(data["series"]),
        )


@dataclass(frozen=True)
class AdaptiveRun:
    """One condition's adaptive run after its earlier trials.

    Attributes
    ----------
    condition_key : str
    seed : int
        The procedure's seed (:func:`derive_adaptive_seed`).
    state : app.procedures.State
        The replayed procedure: ``records``, per-track ``reversals`` and ``threshold``,
        and the family's own estimates (``pse_jnd`` of a staircase, ``pse`` of QUEST+).
    stimuli : tuple of AdaptiveStimulus
        What each earlier trial presented, in order: compare with the stored ones.
    next : AdaptiveStimulus or None
        What the next trial of this condition presents; None when the run is finished
        (the condition's remaining slots are not run).
    """

    condition_key: str
    seed: int
    state: State
    stimuli: tuple[AdaptiveStimulus, ...]
    next: AdaptiveStimulus | None

    @property
    def finished(self) -> bool:
        """No trial is left in this condition's run."""
        return self.next is None

    @property
    def records(self) -> tuple[Record, ...]:
        """The answered trials: level, track, interval, answer and "comparison heavier"."""
        return self.state.records


def _adaptive(protocol: Protocol):
    instrument = protocol.instruments.adaptive
    if instrument is None:
        raise ProtocolError("this protocol has no adaptive instrument")
    return instrument


def _stimulus(protocol: Protocol, condition_key: str, trial) -> AdaptiveStimulus:
    instrument = _adaptive(protocol)
    labels = instrument.comparison.labels()
    label = None
    if labels:
        label = next(lab for kg, lab in labels.items() if abs(kg - trial.level) <= 1e-12 + 1e-9 * abs(kg))
    return AdaptiveStimulus(
        condition_key=condition_key,
        method=protocol.instruments.adaptive_method,  # type: ignore[arg-type]
        comparison=instrument.comparison.kind,
        index=trial.index,
        track=trial.track,
        level_kg=float(trial.level),
        interval=trial.interval,
        reference_label=label,
        series=trial.series,
    )


def procedure_answer(protocol: Protocol, answers: Sequence[Any]) -> str | None:
    """The trial's comparison judgement in the words of :mod:`app.procedures`.

    Parameters
    ----------
    protocol : Protocol
    answers : sequence of dict or object
        The trial's stored answers (ratings included), in order.

    Returns
    -------
    str or None
        ``"first"``/``"second"`` (``interval_judgement``'s ``heavier``) or
        ``"heavier"``/``"lighter"``/``"same"`` (``weight_judgement``'s ``judgement``:
        the box against the reference); None if the trial has no judgement yet.
    """
    _adaptive(protocol)
    found = None
    for answer in answers:
        kind = _get(answer, "kind")
        if kind == "interval_judgement":
            found = _get(answer, "heavier")
        elif kind == "weight_judgement":
            found = _get(answer, "judgement")
    return found


def _get(answer: Any, name: str) -> Any:
    if isinstance(answer, Mapping):
        return answer.get(name)
    return getattr(answer, name, None)


def adaptive_run(
    protocol: Protocol, condition_key: str, *, session_seed: int, trials: Sequence[Sequence[Any]]
) -> AdaptiveRun:
    """Replay one condition's run: what its earlier trials presented and what comes next.

    Parameters
    ----------
    protocol : Protocol
        With an adaptive instrument.
    condition_key : str
        A condition of the protocol.
    session_seed : int
        The session's seed (``ExperimentSession.seed``).
    trials : sequence of sequence of dict
        The condition's earlier **completed** trials, in slot order (for a re-run
        slot, its completed attempt only): each one's stored answers (ratings
        included; the judgement is picked out with :func:`procedure_answer`).

    Returns
    -------
    AdaptiveRun

    Raises
    ------
    ProtocolError
        No adaptive instrument, an unknown condition, a trial without a judgement, or
        judgements that the procedure does not accept (e.g. more trials than the run
        takes).
    """
    instrument = _adaptive(protocol)
    if condition_key not in {c.key for c in protocol.conditions()}:
        raise ProtocolError(f"no condition {condition_key!r} in this protocol")
    seed = derive_adaptive_seed(session_seed, condition_key)
    judgements = []
    for i, answers in enumerate(trials):
        judgement = procedure_answer(protocol, answers)
        if judgement is None:
            raise ProtocolError(f"trial {i} of condition {condition_key!r} has no comparison judgement")
        judgements.append(judgement)
    try:
        state = replay(instrument.procedure_params(), seed, judgements)
    except ProcedureError as exc:
        raise ProtocolError(f"condition {condition_key!r}: {exc}") from exc
    stimuli = tuple(_stimulus(protocol, condition_key, r.trial) for r in state.records)
    upcoming = state.next_trial()
    following = _stimulus(protocol, condition_key, upcoming) if upcoming is not None else None
    return AdaptiveRun(condition_key, seed, state, stimuli, following)


def comparison_mass(protocol: Protocol, condition_key: str, level_kg: float) -> MassCondition:
    """The mass condition the rig renders for a rendered comparison at ``level_kg``.

    m2 is the level. m1 follows the comparison's ``m1``: ``"standard"`` keeps the
    condition's mass law (constant m1, or the exponential law) with only m2 changed;
    a number gives that constant m1 (one reference inertia for every condition).

    Parameters
    ----------
    protocol : Protocol
    condition_key : str
    level_kg : float

    Returns
    -------
    ConstantMass or ExponentialMass
        Unlabelled.
    """
    comparison = _adaptive(protocol).comparison
    if comparison.kind != "rendered":
        raise ProtocolError("only a rendered comparison is rendered by the rig")
    mass = protocol.condition(condition_key).mass
    if comparison.m1 == "standard":
        data = mass.model_dump()
        data.update(label=None, m2=float(level_kg))
        return type(mass).model_validate(data)
    return ConstantMass(m1=float(comparison.m1), m2=float(level_kg))  # type: ignore[arg-type]


def rendered_lifts(
    protocol: Protocol, stimulus: AdaptiveStimulus | Mapping[str, Any]
) -> tuple[ConstantMass | ExponentialMass, ConstantMass | ExponentialMass]:
    """The two lifts of a rendered-comparison trial, in the order the rig runs them.

    Parameters
    ----------
    protocol : Protocol
    stimulus : AdaptiveStimulus or its dict

    Returns
    -------
    (first, second) : tuple of mass conditions
        The standard (the condition's own mass) and :func:`comparison_mass`, the
        comparison in lift ``stimulus.interval``.
    """
    s = AdaptiveStimulus.from_dict(stimulus)
    if s.interval not in (1, 2):
        raise ProtocolError("a rendered-comparison stimulus needs interval 1 or 2")
    standard = protocol.condition(s.condition_key).mass
    comparison = comparison_mass(protocol, s.condition_key, s.level_kg)
    return (comparison, standard) if s.interval == 1 else (standard, comparison)
