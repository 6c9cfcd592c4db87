"""Post-trial instruments: the prompts a subject sees, in order, and which answers fit."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, computed_field

from app.protocols.adaptive import AdaptiveStimulus
from app.protocols.errors import AnswerRejected, ProtocolError
from app.protocols.schema import Protocol, WeightEstimationInstrument

__all__ = [
    "MANEUVERABILITY_SCALE",
    "PERFORMANCE_SCALE",
    "CRITERION_LABELS",
    "JUDGEMENT_LABELS",
    "INTERVAL_LABELS",
    "Choice",
    "Prompt",
    "SeriesOutcome",
    "WeightResult",
    "series_outcome",
    "constant_stimuli_order",
    "required_instruments",
    "next_prompt",
    "upcoming_prompts",
    "validate_answer",
    "trial_complete",
    "weight_result",
]

#: The chapter's 5-point maneuverability scale (Experiment 1).
MANEUVERABILITY_SCALE: tuple[tuple[int, str], ...] = (
    (2, "very easy & comfortable"),
    (1, "easy & comfortable"),
    (0, "borderline"),
    (-1, "uneasy & uncomfortable"),
    (-2, "very uneasy & uncomfortable"),
)
#: The chapter's 7-point performance scale (Experiment 2).
PERFORMANCE_SCALE: tuple[tuple[int, str], ...] = (
    (3, "best"),
    (2, "better"),
    (1, "good"),
    (0, "alike"),
    (-1, "bad"),
    (-2, "worse"),
    (-3, "worst"),
)
CRITERION_LABELS: dict[str, str] = {
    "motion": "Motion",
    "mobility": "Mobility",
    "stability": "Stability",
    "safety": "Safety",
    "naturalness": "Naturalness",
    "ease_of_use": "Ease of use",
}
JUDGEMENT_LABELS: dict[str, str] = {"heavier": "heavier", "same": "the same", "lighter": "lighter"}
INTERVAL_LABELS: dict[str, str] = {"first": "the first", "second": "the second"}

_SERIES_JUDGEMENTS = ("heavier", "same", "lighter")
_FORCED_JUDGEMENTS = ("heavier", "lighter")
_INTERVALS = ("first", "second")
_ANSWER_KINDS = ("maneuverability", "performance", "weight_judgement", "weight_estimate", "interval_judgement")
Method = Literal["descending_series", "constant_stimuli", "staircase", "quest", "method_of_limits"]
_MODEL = ConfigDict(extra="forbid", frozen=True)


class Choice(BaseModel):
    """One button on the tablet."""

    model_config = _MODEL

    value: int | str
    label: str


class Prompt(BaseModel):
    """The next question of a trial.

    ``reference_kg`` is for the service; the subject sees only ``reference_label``
    (use :meth:`for_subject`). An adaptive trial asks one comparison:
    ``weight_judgement`` against a reference weight, or ``interval_judgement``
    ("first" or "second") after two rendered lifts; ``method`` names the adaptive
    instrument. Which lift rendered the comparison is never in a prompt.
    """

    model_config = _MODEL

    kind: Literal["maneuverability", "performance", "weight_judgement", "interval_judgement"]
    question: str
    choices: tuple[Choice, ...]
    criterion: str | None = None
    criterion_label: str | None = None
    reference_kg: float | None = None
    reference_label: str | None = None
    method: Method | None = None
    presentation: int | None = None  # 0-based step of the weight instrument
    presentations: int | None = None  # steps at most (series) or exactly (constant stimuli); 1 when adaptive

    @computed_field  # type: ignore[prop-decorator]
    @property
    def allowed(self) -> tuple[int | str, ...]:
        """The values an answer may take."""
        return tuple(c.value for c in self.choices)

    def for_subject(self) -> dict[str, Any]:
        """JSON-able form without the reference's mass.

        Returns
        -------
        dict
        """
        return self.model_dump(mode="json", exclude={"reference_kg"})


@dataclass(frozen=True)
class SeriesOutcome:
    """State of a descending series.

    ``censored`` is ``"above"`` (heavier than the heaviest reference) or ``"below"``
    (lighter than every reference); then ``estimate_kg`` is ``None``.
    """

    done: bool
    estimate_kg: float | None
    censored: Literal["below", "above"] | None
    next_reference_kg: float | None = None
    steps: int = 0


@dataclass(frozen=True)
class WeightResult:
    """What the weight instrument of a trial yielded so far."""

    method: Literal["descending_series", "constant_stimuli"]
    done: bool
    source: Literal["series", "direct", "constant_stimuli"] | None
    estimate_kg: float | None = None
    censored: Literal["below", "above"] | None = None
    #: Constant stimuli: reference (kg) -> (times the box was judged heavier, presentations).
    heavier_counts: dict[float, tuple[int, int]] = field(default_factory=dict)


def series_outcome(references: Sequence[float], judgements: Sequence[str]) -> SeriesOutcome:
    """Outcome of a descending series.

    The references are presented from the heaviest down (they are sorted here). The
    series stops at the first reference the box is judged ``"same"`` as or
    ``"heavier"`` than. ``"same"``: the estimate is that reference. ``"heavier"``: the
    midpoint between it and the reference before; at the first reference, censored
    ``"above"``. ``"lighter"`` than every reference: censored ``"below"``.

    Parameters
    ----------
    references : sequence of float
        Reference masses (kg), distinct.
    judgements : sequence of str
        ``"heavier"``, ``"same"`` or ``"lighter"``: the box against each reference
        presented so far.

    Returns
    -------
    SeriesOutcome

    Raises
    ------
    ValueError
        An unknown judgement, or judgements after the series has stopped.
    """
    refs = sorted((float(r) for r in references), reverse=True)
    if not refs:
        raise ValueError("references must not be empty")
    for i, judgement in enumerate(judgements):
        if judgement not in _SERIES_JUDGEMENTS:
            raise ValueError(f"judgement {i} must be 'heavier', 'same' or 'lighter', not {judgement!r}")
        if i >= len(refs):
            raise ValueError("more judgements than references")
        stop = judgement != "lighter"
        if stop and i != len(judgements) - 1:
            raise ValueError(f"the series stopped at judgement {i}; later judgements do not belong to it")
        if judgement == "same":
            return SeriesOutcome(True, refs[i], None, None, i + 1)
        if judgement == "heavier":
            if i == 0:
                return SeriesOutcome(True, None, "above", None, 1)
            return SeriesOutcome(True, (refs[i - 1] + refs[i]) / 2, None, None, i + 1)
    steps = len(judgements)
    if steps == len(refs):
        return SeriesOutcome(True, None, "below", None, steps)
    return SeriesOutcome(False, None, None, refs[steps], steps)


def constant_stimuli_order(references: Sequence[float], repeats: int, seed: int) -> list[float]:
    """Presentation order for the method of constant stimuli.

    Each reference ``repeats`` times, permuted by
    ``numpy.random.Generator(numpy.random.PCG64(seed)).permutation``.

    Parameters
    ----------
    references : sequence of float
        Reference masses (kg) in protocol order.
    repeats : int
        Presentations of each reference, ``>= 1``.
    seed : int
        The trial's seed, ``>= 0``.

    Returns
    -------
    list of float
        ``len(references) * repeats`` masses.
    """
    if repeats < 1:
        raise ValueError("repeats must be >= 1")
    if seed < 0:
        raise ValueError("seed must be >= 0")
    items = [float(r) for r in references for _ in range(repeats)]
    rng = np.random.Generator(np.random.PCG64(int(seed)))
    return [items[int(i)] for i in rng.permutation(len(items))]


def required_instruments(protocol: Protocol) -> tuple[str, ...]:
    """The enabled instruments, in prompt order.

    Parameters
    ----------
    protocol : Protocol

    Returns
    -------
    tuple of str
        A subsequence of ``("maneuverability", "performance", "weight_estimation")``,
        or of ``("maneuverability", "performance", <the adaptive instrument>)``.
    """
    ins = protocol.instruments
    out = []
    if ins.maneuverability:
        out.append("maneuverability")
    if ins.performance is not None:
        out.append("performance")
    if ins.weight_estimation is not None:
        out.append("weight_estimation")
    if ins.adaptive_method is not None:
        out.append(ins.adaptive_method)
    return tuple(out)


# --- trial state ---------------------------------------------------------------------


@dataclass
class _TrialState:
    protocol: Protocol
    trial_seed: int
    stimulus: AdaptiveStimulus | None = None
    maneuverability: int | None = None
    performance: dict[str, int] = field(default_factory=dict)
    judgements: list[str] = field(default_factory=list)
    estimate_kg: float | None = None
    _steps: list[float] | None = None

    @property
    def weight(self) -> WeightEstimationInstrument | None:
        return self.protocol.instruments.weight_estimation

    def steps(self) -> list[float]:
        """Reference masses in presentation order (a series may stop early)."""
        if self._steps is None:
            w = self.weight
            assert w is not None
            if w.method == "descending_series":
                self._steps = sorted(w.references_kg, reverse=True)
            else:
                self._steps = constant_stimuli_order(w.references_kg, w.repeats, self.trial_seed)
        return self._steps

    def weight_done(self) -> bool:
        if self.stimulus is not None:
            return bool(self.judgements)
        w = self.weight
        if w is None or self.estimate_kg is not None:
            return True
        if w.method == "descending_series":
            return series_outcome(w.references_kg, self.judgements).done
        return len(self.judgements) >= len(self.steps())


def _get(answer: Any, name: str) -> Any:
    if isinstance(answer, Mapping):
        return answer.get(name)
    return getattr(answer, name, None)


def _integer(value: Any, name: str, low: int, high: int) -> int:
    rule = f"must be an integer from {low} to {high}"
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise AnswerRejected(name, rule)
    if isinstance(value, (float, np.floating)):
        if not math.isfinite(value) or not float(value).is_integer():
            raise AnswerRejected(name, rule)
    value = int(value)
    if not low <= value <= high:
        raise AnswerRejected(name, rule)
    return value


def _apply(state: _TrialState, answer: Any) -> None:
    """Check one answer against the state and record it (raises AnswerRejected)."""
    protocol = state.protocol
    ins = protocol.instruments
    kind = _get(answer, "kind")
    if kind not in _ANSWER_KINDS:
        raise AnswerRejected("kind", "must be one of " + ", ".join(repr(k) for k in _ANSWER_KINDS))

    if kind == "maneuverability":
        if not ins.maneuverability:
            raise AnswerRejected("kind", "maneuverability is not enabled in this protocol")
        if state.maneuverability is not None:
            raise AnswerRejected("kind", "maneuverability is already answered for this trial")
        state.maneuverability = _integer(_get(answer, "value"), "value", -2, 2)
        return

    if kind == "performance":
        if ins.performance is None:
            raise AnswerRejected("kind", "performance is not enabled in this protocol")
        criterion = _get(answer, "criterion")
        if criterion not in ins.performance.criteria:
            raise AnswerRejected("criterion", "must be one of " + ", ".join(ins.performance.criteria))
        if criterion in state.performance:
            raise AnswerRejected("criterion", f"{criterion} is already answered for this trial")
        state.performance[criterion] = _integer(_get(answer, "value"), "value", -3, 3)
        return

    if state.stimulus is not None:
        _apply_adaptive(state, kind, answer)
        return
    if kind == "interval_judgement":
        raise AnswerRejected("kind", "interval_judgement needs an adaptive instrument with a rendered comparison")
    w = ins.weight_estimation
    if w is None:
        raise AnswerRejected("kind", "weight estimation is not enabled in this protocol")
    if state.weight_done():
        raise AnswerRejected("kind", "weight estimation is already complete for this trial")

    if kind == "weight_estimate":
        value = _get(answer, "value_kg")
        if (
            isinstance(value, bool)
            or not isinstance(value, (int, float, np.integer, np.floating))
            or not math.isfinite(value)
            or not 0 < value <= 100
        ):
            raise AnswerRejected("value_kg", "must be a number of kg > 0 and <= 100")
        state.estimate_kg = float(value)
        return

    # weight_judgement: strictly the current step of the series / presentation order.
    step = len(state.judgements)
    current = state.steps()[step]
    label = w.labels()[current]
    ref_kg = _get(answer, "reference_kg")
    ref_label = _get(answer, "reference_label")
    if ref_kg is None and ref_label is None:
        raise AnswerRejected("reference_kg", "reference_kg or reference_label is required")
    if ref_kg is not None:
        if (
            isinstance(ref_kg, bool)
            or not isinstance(ref_kg, (int, float, np.integer, np.floating))
            or not math.isclose(float(ref_kg), current, rel_tol=1e-9, abs_tol=1e-12)
        ):
            raise AnswerRejected("reference_kg", f"must be the current reference (label {label})")
    if ref_label is not None and ref_label != label:
        raise AnswerRejected("reference_label", f"must be the current reference's label {label}")
    judgement = _get(answer, "judgement")
    allowed = _SERIES_JUDGEMENTS if w.method == "descending_series" else _FORCED_JUDGEMENTS
    if judgement not in allowed:
        if w.method == "constant_stimuli":
            rule = "must be 'heavier' or 'lighter' (forced choice in constant_stimuli)"
        else:
            rule = "must be 'heavier', 'same' or 'lighter'"
        raise AnswerRejected("judgement", rule)
    state.judgements.append(judgement)


def _adaptive_choices(protocol: Protocol) -> tuple[str, ...]:
    limits = protocol.instruments.method_of_limits
    return _SERIES_JUDGEMENTS if limits is not None and limits.allow_same else _FORCED_JUDGEMENTS


def _apply_adaptive(state: _TrialState, kind: str, answer: Any) -> None:
    """The one comparison of an adaptive trial (raises AnswerRejected)."""
    stimulus = state.stimulus
    assert stimulus is not None
    method = state.protocol.instruments.adaptive_method
    if kind == "weight_estimate":
        raise AnswerRejected("kind", f"weight_estimate does not fit {method} (one comparison per trial)")
    if stimulus.comparison == "rendered":
        wanted, what = "interval_judgement", "two rendered lifts"
    else:
        wanted, what = "weight_judgement", "the box with a reference weight"
    if kind != wanted:
        raise AnswerRejected("kind", f"must be {wanted!r}: this {method} trial compares {what}")
    if state.judgements:
        raise AnswerRejected("kind", "the comparison is already judged for this trial")
    if kind == "interval_judgement":
        heavier = _get(answer, "heavier")
        if heavier not in _INTERVALS:
            raise AnswerRejected("heavier", "must be 'first' or 'second' (the lift that felt heavier)")
        state.judgements.append(heavier)
        return
    label = stimulus.reference_label
    ref_kg = _get(answer, "reference_kg")
    ref_label = _get(answer, "reference_label")
    if ref_kg is None and ref_label is None:
        raise AnswerRejected("reference_kg", "reference_kg or reference_label is required")
    if ref_kg is not None and (
        isinstance(ref_kg, bool)
        or not isinstance(ref_kg, (int, float, np.integer, np.floating))
        or not math.isclose(float(ref_kg), stimulus.level_kg, rel_tol=1e-9, abs_tol=1e-12)
    ):
        raise AnswerRejected("reference_kg", f"must be the current reference (label {label})")
    if ref_label is not None and ref_label != label:
        raise AnswerRejected("reference_label", f"must be the current reference's label {label}")
    judgement = _get(answer, "judgement")
    allowed = _adaptive_choices(state.protocol)
    if judgement not in allowed:
        raise AnswerRejected(
            "judgement", "must be " + ", ".join(repr(v) for v in allowed[:-1]) + f" or {allowed[-1]!r}"
        )
    state.judgements.append(judgement)


def _stimulus_of(protocol: Protocol, stimulus: Any) -> AdaptiveStimulus | None:
    method = protocol.instruments.adaptive_method
    if method is None:
        if protocol.optimize is not None and isinstance(stimulus, dict) and stimulus.get("kind") == "optimize":
            return None  # the setting the rig ran: it asks nothing of its own
        if stimulus is not None:
            raise ProtocolError("an adaptive stimulus was given, but this protocol has no adaptive instrument")
        return None
    if stimulus is None:
        raise ProtocolError(f"a {method} trial needs its adaptive stimulus (stimulus=; see app.protocols.adaptive_run)")
    out = AdaptiveStimulus.from_dict(stimulus)
    comparison = protocol.instruments.adaptive.comparison.kind  # type: ignore[union-attr]
    if out.method != method or out.comparison != comparison:
        raise ProtocolError(
            f"the stimulus is for a {out.method} trial with a {out.comparison} comparison; "
            f"this protocol runs {method} with a {comparison} comparison"
        )
    return out


def _replay(protocol: Protocol, answers: Sequence[Any], trial_seed: int, stimulus: Any = None) -> _TrialState:
    state = _TrialState(protocol, trial_seed, _stimulus_of(protocol, stimulus))
    for i, answer in enumerate(answers):
        try:
            _apply(state, answer)
        except AnswerRejected as exc:
            raise AnswerRejected(exc.field, f"{exc.rule} (answer {i} of the trial so far)") from None
    return state


def _rating_choices(scale: tuple[tuple[int, str], ...]) -> tuple[Choice, ...]:
    return tuple(Choice(value=v, label=f"{v:+d} {text}" if v else f"0 {text}") for v, text in scale)


def _prompt(state: _TrialState) -> Prompt | None:
    ins = state.protocol.instruments
    if ins.maneuverability and state.maneuverability is None:
        return Prompt(
            kind="maneuverability",
            question="How easy and comfortable was it to manipulate the box?",
            choices=_rating_choices(MANEUVERABILITY_SCALE),
        )
    if ins.performance is not None:
        for criterion in ins.performance.criteria:
            if criterion not in state.performance:
                label = CRITERION_LABELS.get(criterion, criterion.replace("_", " ").capitalize())
                return Prompt(
                    kind="performance",
                    question=f"How do you rate the system on {label.lower()}?",
                    choices=_rating_choices(PERFORMANCE_SCALE),
                    criterion=criterion,
                    criterion_label=label,
                )
    if state.stimulus is not None:
        return None if state.judgements else _adaptive_prompt(state)
    w = ins.weight_estimation
    if w is not None and not state.weight_done():
        step = len(state.judgements)
        reference = state.steps()[step]
        if w.method == "descending_series":
            question = "Is the box heavier than, the same as, or lighter than this reference?"
            values = _SERIES_JUDGEMENTS
        else:
            question = "Is the box heavier or lighter than this reference?"
            values = _FORCED_JUDGEMENTS
        return Prompt(
            kind="weight_judgement",
            question=question,
            choices=tuple(Choice(value=v, label=JUDGEMENT_LABELS[v]) for v in values),
            reference_kg=reference,
            reference_label=w.labels()[reference],
            method=w.method,
            presentation=step,
            presentations=len(state.steps()),
        )
    return None


def _adaptive_prompt(state: _TrialState) -> Prompt:
    stimulus = state.stimulus
    assert stimulus is not None
    method = state.protocol.instruments.adaptive_method
    if stimulus.comparison == "rendered":
        return Prompt(
            kind="interval_judgement",
            question="Which lift felt heavier, the first or the second?",
            choices=tuple(Choice(value=v, label=INTERVAL_LABELS[v]) for v in _INTERVALS),
            method=method,
            presentation=0,
            presentations=1,
        )
    values = _adaptive_choices(state.protocol)
    if "same" in values:
        question = "Is the box heavier than, the same as, or lighter than this reference?"
    else:
        question = "Is the box heavier or lighter than this reference?"
    return Prompt(
        kind="weight_judgement",
        question=question,
        choices=tuple(Choice(value=v, label=JUDGEMENT_LABELS[v]) for v in values),
        reference_kg=stimulus.level_kg,
        reference_label=stimulus.reference_label,
        method=method,
        presentation=0,
        presentations=1,
    )


def next_prompt(protocol: Protocol, answers: Sequence[Any], *, trial_seed: int, stimulus: Any = None) -> Prompt | None:
    """The next question of a trial, or ``None`` when the trial is complete.

    Order: maneuverability (if enabled), the performance criteria in protocol order,
    then the weight instrument step by step. The first rating not yet answered comes
    first, whatever order earlier ratings were given in.

    Parameters
    ----------
    protocol : Protocol
    answers : sequence of dict or object
        The trial's accepted answers so far, in the order given, shaped like the
        API's bodies: ``{"kind": "maneuverability", "value": 2}``,
        ``{"kind": "performance", "criterion": "safety", "value": 3}``,
        ``{"kind": "weight_judgement", "reference_kg": 0.05, "judgement": "heavier"}``,
        ``{"kind": "weight_estimate", "value_kg": 0.03}``.
    trial_seed : int
        The trial's seed (:attr:`ScheduleSlot.trial_seed`); orders constant stimuli.
    stimulus : AdaptiveStimulus or dict, optional
        Required with an adaptive instrument (refused without one): what the trial
        presents, as :func:`app.protocols.adaptive_run` gave it and the server stored
        it. The trial then asks its ratings, then one comparison:
        ``{"kind": "weight_judgement", "reference_kg": <level>, "judgement":
        "heavier" | "lighter"}`` (``"same"`` too with ``allow_same``) for reference
        weights, ``{"kind": "interval_judgement", "heavier": "first" | "second"}`` for
        a rendered comparison.

    Returns
    -------
    Prompt or None

    Raises
    ------
    AnswerRejected
        The answers so far break the rules (see :func:`validate_answer`).
    ProtocolError
        An adaptive protocol without ``stimulus``, or a stimulus that does not fit.
    """
    return _prompt(_replay(protocol, answers, trial_seed, stimulus))


def upcoming_prompts(
    protocol: Protocol,
    answers: Sequence[Any],
    *,
    trial_seed: int,
    assume: Callable[[Prompt], Any],
    stimulus: Any = None,
) -> list[Prompt]:
    """Every prompt still to come in a trial, in order, were each answered ``assume(prompt)``.

    The answers so far are replayed once and the assumed answers applied one by one, so
    the cost is linear in the trial's prompts (calling `next_prompt` once per prompt
    replays the whole trial each time: quadratic, seconds for a long constant-stimuli
    trial). Raises like `next_prompt`; an assumed answer must be one the prompt accepts.
    """
    state = _replay(protocol, answers, trial_seed, stimulus)
    plan: list[Prompt] = []
    while (prompt := _prompt(state)) is not None:
        plan.append(prompt)
        _apply(state, assume(prompt))
    return plan


def validate_answer(
    protocol: Protocol, answers_so_far: Sequence[Any], answer: Any, *, trial_seed: int, stimulus: Any = None
) -> None:
    """Check that ``answer`` may follow ``answers_so_far``.

    Ratings (maneuverability, each performance criterion) are accepted in any order,
    once each, for enabled instruments only. Weight judgements are strict: they must
    name the current reference (``reference_kg`` or ``reference_label``) and a
    judgement the method allows (no ``"same"`` in constant stimuli). A
    ``weight_estimate`` (a direct estimate, kg > 0) is accepted while the weight
    instrument is enabled and not complete, and completes it. An adaptive trial
    takes exactly one comparison judgement, for its stimulus: a ``weight_judgement``
    naming the stimulus's reference, or an ``interval_judgement``.

    Parameters
    ----------
    protocol : Protocol
    answers_so_far : sequence of dict or object
    answer : dict or object
    trial_seed : int
    stimulus : AdaptiveStimulus or dict, optional
        The trial's adaptive stimulus (see :func:`next_prompt`).

    Raises
    ------
    AnswerRejected
        With the field at fault and the rule broken.
    """
    state = _replay(protocol, answers_so_far, trial_seed, stimulus)
    _apply(state, answer)


def trial_complete(protocol: Protocol, answers: Sequence[Any], *, trial_seed: int, stimulus: Any = None) -> bool:
    """Whether every enabled instrument is answered.

    Parameters
    ----------
    protocol : Protocol
    answers : sequence of dict or object
    trial_seed : int
    stimulus : AdaptiveStimulus or dict, optional
        The trial's adaptive stimulus (see :func:`next_prompt`).

    Returns
    -------
    bool
    """
    return next_prompt(protocol, answers, trial_seed=trial_seed, stimulus=stimulus) is None


def weight_result(protocol: Protocol, answers: Sequence[Any], *, trial_seed: int) -> WeightResult | None:
    """What the weight instrument yielded so far (``None`` if not enabled).

    A direct ``weight_estimate`` wins (``source="direct"``). Otherwise a descending
    series gives its :func:`series_outcome`; constant stimuli give, for each
    reference, (times the box was judged heavier, presentations so far). The
    psychometric fit belongs to the analysis, not here.

    Parameters
    ----------
    protocol : Protocol
    answers : sequence of dict or object
    trial_seed : int

    Returns
    -------
    WeightResult or None
    """
    w = protocol.instruments.weight_estimation
    if w is None:
        return None
    state = _replay(protocol, answers, trial_seed)
    if state.estimate_kg is not None:
        return WeightResult(w.method, True, "direct", state.estimate_kg)
    if w.method == "descending_series":
        out = series_outcome(w.references_kg, state.judgements)
        return WeightResult(w.method, out.done, "series", out.estimate_kg, out.censored)
    counts: dict[float, tuple[int, int]] = {r: (0, 0) for r in w.references_kg}
    for ref, judgement in zip(state.steps(), state.judgements):
        heavier, shown = counts[ref]
        counts[ref] = (heavier + (judgement == "heavier"), shown + 1)
    return WeightResult(w.method, state.weight_done(), "constant_stimuli", heavier_counts=counts)
