"""The versioned experiment protocol: masses, boxes, rig, instruments and order."""

from __future__ import annotations

import hashlib
import json
import math
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    SerializerFunctionWrapHandler,
    Tag,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_serializer,
    model_validator,
)
from pydantic_core import InitErrorDetails, PydanticCustomError

from app.procedures import InterleavedParams, LimitsParams, QuestParams, StaircaseParams, target_probability
from app.protocols.designs import (
    latin_square_row,
    longest_run,
    run_limit_feasible,
    williams_rows,
    williams_square_row,
)
from app.validation import Name, Text, describe_errors

__all__ = [
    "NAME_PATTERN",
    "DEFAULT_CRITERIA",
    "MAX_CONDITIONS",
    "MAX_TRIALS",
    "ConstantMass",
    "ExponentialMass",
    "MassCondition",
    "BoxSize",
    "RigParameters",
    "PerformanceInstrument",
    "WeightEstimationInstrument",
    "Comparison",
    "StepChange",
    "StaircaseTrack",
    "StaircaseInstrument",
    "QuestGrid",
    "QuestInstrument",
    "LimitsInstrument",
    "AdaptiveInstrument",
    "ADAPTIVE_METHODS",
    "Instruments",
    "OptimizeObjective",
    "OptimizeConfirmation",
    "OptimizeSpec",
    "OPTIMIZE_PARAMETERS",
    "Order",
    "FidelityLimits",
    "Condition",
    "Protocol",
    "canonical_json",
    "FieldProblem",
    "validation_problems",
]

#: Names of mass laws, boxes and criteria go into condition keys ("law=1.a|size=small"),
#: so they may not contain the key's separators.
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,39}$"
CRITERION_PATTERN = r"^[a-z][a-z0-9_]{0,39}$"

#: The six criteria of the chapter's Experiment 2.
DEFAULT_CRITERIA: tuple[str, ...] = (
    "motion",
    "mobility",
    "stability",
    "safety",
    "naturalness",
    "ease_of_use",
)

_MODEL = ConfigDict(extra="forbid", frozen=True)

#: Bounds on one session, so a shared file cannot ask for an unbounded design.
MAX_CONDITIONS = 500
MAX_TRIALS = 2000


def _at_least(minimum: float) -> AfterValidator:
    """The smallest value that is still physical (``gt=0`` lets 1e-320 through, a denormal
    that the simulation divides by); the ``>= minimum`` rule, worded as pydantic's."""

    def check(value: float | None) -> float | None:
        if value is not None and value < minimum:
            raise PydanticCustomError("greater_than_equal", "Input should be >= {ge}", {"ge": minimum})
        return value

    return AfterValidator(check)


#: A mass: 1 g to 100 kg.
Kg = Annotated[float, Field(gt=0, le=100, allow_inf_nan=False), _at_least(0.001)]
# A difference or spread of weights (a JND grid, a posterior SD): finer than any mass.
KgSpread = Annotated[float, Field(gt=0, le=100, allow_inf_nan=False), _at_least(1e-5)]


def canonical_json(data: Any) -> str:
    """Serialize JSON-able data canonically: sorted keys, no whitespace, UTF-8 text.

    Parameters
    ----------
    data : Any
        JSON-able value (dicts, lists, str, int, float, bool, None).

    Returns
    -------
    str
        The same data always gives the same text, whatever the dict order.
    """
    return json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False)


class FieldProblem(BaseModel):
    """One broken rule of a protocol document, for forms and 422 bodies."""

    model_config = ConfigDict(frozen=True)

    field: str
    rule: str

    def __str__(self) -> str:
        return f"{self.field} {self.rule}" if self.field else self.rule


def validation_problems(error: ValidationError) -> list[FieldProblem]:
    """Turn a pydantic error into ``field rule`` pairs such as ``m1 must be > 0``.

    Parameters
    ----------
    error : pydantic.ValidationError

    Returns
    -------
    list of FieldProblem
        ``field`` is the dotted path with list indices in brackets and the union tag
        left out (``mass_conditions[0].m1``); ``rule`` says what is required. The
        wording is :func:`app.validation.describe_errors`', shared with the API.
    """

    out = []
    for item in describe_errors(list(error.errors(include_url=False))):
        field, msg = item["field"], item["msg"]
        rule = msg[len(field) + 1 :] if msg.startswith(field + " ") else msg
        out.append(FieldProblem(field=field, rule=rule))
    return out


def _num(x: float) -> str:
    # repr is the shortest round-tripping form, identical on every platform.
    return repr(float(x))


def _plain_num(x: float) -> str:
    # "2", not "2.0", in a rule's text
    return str(int(x)) if float(x).is_integer() else repr(float(x))


class ConstantMass(BaseModel):
    """A mass set (m1, m2) with m1 constant over the trial (Experiment 1)."""

    model_config = _MODEL

    kind: Literal["constant"] = "constant"
    label: str | None = Field(default=None, pattern=NAME_PATTERN)
    m1: Kg = Field(description="inertial mass, kg")
    m2: Kg = Field(description="mass of the resistive ('gravitational') term, kg")

    @property
    def name(self) -> str:
        """The label if given, else ``"m1=<m1>|m2=<m2>"``."""
        return self.label if self.label is not None else f"m1={_num(self.m1)}|m2={_num(self.m2)}"

    @property
    def key(self) -> str:
        """The mass part of a condition key."""
        return f"law={self.label}" if self.label is not None else self.name

    @property
    def m1_kg(self) -> float:
        """m1 (kg)."""
        return self.m1


class ExponentialMass(BaseModel):
    """The novel law: m1(t) = final + amplitude·exp(−rate·(t − t_on)) once |vc| > threshold."""

    model_config = _MODEL

    kind: Literal["exponential"] = "exponential"
    label: str | None = Field(default=None, pattern=NAME_PATTERN)
    final: Kg = Field(description="m1 after the decay, kg")
    amplitude: Kg = Field(description="extra m1 at the start, kg")
    rate: Annotated[float, _at_least(0.001)] = Field(gt=0, le=1000, allow_inf_nan=False, description="decay rate, 1/s")
    threshold: Annotated[float, _at_least(1e-4)] = Field(
        default=0.01, gt=0, le=10, allow_inf_nan=False, description="|vc| that starts the decay, m/s"
    )
    m2: Kg = Field(default=0.03, description="mass of the resistive term, kg")

    @property
    def name(self) -> str:
        """The label if given, else a canonical description of the law."""
        if self.label is not None:
            return self.label
        return (
            f"exp(final={_num(self.final)},amplitude={_num(self.amplitude)},"
            f"rate={_num(self.rate)},threshold={_num(self.threshold)})|m2={_num(self.m2)}"
        )

    @property
    def key(self) -> str:
        """The mass part of a condition key."""
        return f"law={self.name}"

    @property
    def m1_kg(self) -> float:
        """The final m1 (kg)."""
        return self.final


def _mass_kind(value: Any) -> str:
    # A bare mass set {"m1": .., "m2": ..} is the constant law.
    if isinstance(value, dict):
        return value.get("kind", "constant")
    return getattr(value, "kind", "constant")


MassCondition = Annotated[
    Annotated[ConstantMass, Tag("constant")] | Annotated[ExponentialMass, Tag("exponential")],
    Discriminator(
        _mass_kind,
        custom_error_type="mass_kind",
        custom_error_message="kind must be 'constant' or 'exponential'",
    ),
]


class BoxSize(BaseModel):
    """A box (the power-assisted object); dimensions in cm."""

    model_config = _MODEL

    name: str = Field(pattern=NAME_PATTERN)
    length_cm: Annotated[float, _at_least(0.1)] = Field(gt=0, le=200, allow_inf_nan=False)
    width_cm: Annotated[float, _at_least(0.1)] = Field(gt=0, le=200, allow_inf_nan=False)
    height_cm: Annotated[float, _at_least(0.1)] = Field(gt=0, le=200, allow_inf_nan=False)

    @property
    def volume_cm3(self) -> float:
        """Length × width × height (cm³)."""
        return self.length_cm * self.width_cm * self.height_cm


class RigParameters(BaseModel):
    """Optional overrides of the simulator defaults; ``None`` keeps the default."""

    model_config = _MODEL

    # Each from its smallest physical value (a 10 µs step is a 100 kHz loop) to its largest.
    gain: Annotated[float | None, _at_least(1e-3)] = Field(
        default=None, gt=0, le=10_000, allow_inf_nan=False, description="G, 1/s"
    )
    servo_tau: Annotated[float | None, _at_least(1e-4)] = Field(
        default=None, gt=0, le=10, allow_inf_nan=False, description="s"
    )
    mu: float | None = Field(default=None, ge=0, le=10, allow_inf_nan=False, description="friction scale, 1")
    v_eps: Annotated[float | None, _at_least(1e-6)] = Field(
        default=None, gt=0, le=1, allow_inf_nan=False, description="m/s"
    )
    g: Annotated[float | None, _at_least(0.1)] = Field(
        default=None, gt=0, le=100, allow_inf_nan=False, description="m/s²"
    )
    dt: Annotated[float | None, _at_least(1e-5)] = Field(
        default=None, gt=0, le=0.01, allow_inf_nan=False, description="step, s"
    )
    stroke: Annotated[float | None, _at_least(1e-3)] = Field(
        default=None, gt=0, le=5, allow_inf_nan=False, description="slider travel, m"
    )

    def overrides(self) -> dict[str, float]:
        """The parameters that are set, as ``{name: value}``.

        Returns
        -------
        dict of str to float
        """
        return {k: v for k, v in self.model_dump().items() if v is not None}


class FidelityLimits(BaseModel):
    """When a trial's stimulus-fidelity check flags it (docs/rig.md justifies the defaults in JNDs).

    A trial is flagged when a figure passes its limit: apparent m1 or friction off the
    commanded by more than the relative limit, the loop latency or the velocity tracking
    error over theirs, more late or missed samples than allowed, or the session's force
    calibration's gain off 1 by more than ``force_gain_rel``.
    """

    model_config = _MODEL

    m1_rel: float = Field(
        default=0.10, gt=0, le=10, allow_inf_nan=False, description="|apparent m1 / commanded − 1| above this, 1"
    )
    friction_rel: float = Field(
        default=0.20, gt=0, le=10, allow_inf_nan=False, description="|apparent / commanded friction − 1| above this, 1"
    )
    latency_ms: float = Field(
        default=20.0, gt=0, le=1000, allow_inf_nan=False, description="loop latency above this, ms"
    )
    tracking_rms: float = Field(
        default=0.01,
        gt=0,
        le=10,
        allow_inf_nan=False,
        description="RMS of commanded − measured velocity above this, m/s",
    )
    late_samples: int = Field(default=20, ge=0, le=1_000_000, description="late or missed samples above this")
    force_gain_rel: float = Field(
        default=0.10,
        gt=0,
        le=10,
        allow_inf_nan=False,
        description="|force gain − 1| of the session's force calibration above this, 1",
    )

    @model_serializer(mode="wrap")
    def _leave_out_default_force_gain(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        # Left out while at its default, so a fidelity section written before the field
        # keeps its protocol's hash.
        data = handler(self)
        if data.get("force_gain_rel") == 0.10:
            data.pop("force_gain_rel")
        return data


class PerformanceInstrument(BaseModel):
    """The 7-point rating of the system (−3 worst … +3 best) on each criterion."""

    model_config = _MODEL

    criteria: tuple[Annotated[str, Field(pattern=CRITERION_PATTERN)], ...] = Field(
        default=DEFAULT_CRITERIA, min_length=1, max_length=20
    )

    @field_validator("criteria")
    @classmethod
    def _unique_criteria(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        dupes = sorted({c for c in value if value.count(c) > 1})
        if dupes:
            raise ValueError(f"criteria must be unique (repeated: {', '.join(dupes)})")
        return value


class WeightEstimationInstrument(BaseModel):
    """Perceived-weight estimation against reference weights."""

    model_config = _MODEL

    method: Literal["descending_series", "constant_stimuli"] = "descending_series"
    references_kg: tuple[Kg, ...] = Field(min_length=1, max_length=26)
    repeats: int = Field(default=1, ge=1, le=50, validate_default=True)

    @field_validator("references_kg")
    @classmethod
    def _distinct_references(cls, value: tuple[float, ...]) -> tuple[float, ...]:
        for i, a in enumerate(value):
            for b in value[:i]:
                if math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12):
                    raise ValueError(f"references_kg must be distinct ({_num(a)} kg is repeated)")
        return value

    @field_validator("repeats")
    @classmethod
    def _repeats_for_constant_stimuli(cls, value: int, info: ValidationInfo) -> int:
        if info.data.get("method") == "descending_series" and value != 1:
            raise ValueError("repeats must be 1 with method 'descending_series' (it applies to 'constant_stimuli')")
        return value

    def labels(self) -> dict[float, str]:
        """Reference mass → the label the subject sees (A, B, … in protocol order).

        Returns
        -------
        dict of float to str
        """
        return {ref: chr(ord("A") + i) for i, ref in enumerate(self.references_kg)}


# --- adaptive instruments ------------------------------------------------------------

#: Track names appear in exports and reports next to the condition key.
TRACK_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_-]{0,19}$"
#: Largest step of a log-scale staircase, in natural-log units (a factor of e**2, about 7.4).
MAX_LOG_STEP = 2.0
#: Largest QUEST+ likelihood table (stimuli × PSE × JND × lapse values): a replay of a
#: condition's run then takes milliseconds and a few MB.
MAX_QUEST_CELLS = 500_000
#: The adaptive instruments, by their field name in ``instruments``.
ADAPTIVE_METHODS = ("staircase", "quest", "method_of_limits")


def _rule_errors(problems: list[tuple[tuple[str | int, ...], str, Any]]) -> ValidationError:
    """A ValidationError whose items sit at ``loc`` (relative to the field being validated).

    Raised inside a validator, pydantic prefixes each ``loc`` with the field's own path,
    so a rule that needs several fields still names the one at fault
    (``instruments.staircase.tracks[1].step_up must be ...``).
    """
    return ValidationError.from_exception_data(
        "Protocol",
        [
            InitErrorDetails(type=PydanticCustomError("protocol_rule", rule), loc=loc, input=value)
            for loc, rule, value in problems
        ],
    )


def _rounded(values: Any) -> tuple[float, ...]:
    # 12 significant digits: the same grid on every platform, whatever libm's last ulp.
    return tuple(float(f"{float(v):.12g}") for v in values)


def _distinct(name: str, value: tuple[float, ...] | None) -> tuple[float, ...] | None:
    if value is None:
        return value
    for i, a in enumerate(value):
        for b in value[:i]:
            if math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12):
                raise ValueError(f"{name} must be distinct ({_num(a)} kg is repeated)")
    return value


class Comparison(BaseModel):
    """What the box (the standard) is compared with in an adaptive trial.

    ``kind="reference"``: physical reference weights (``references_kg``, labelled A, B, …
    in the order listed); after the box the runner hands over the one the procedure
    chose and the subject says whether the box felt heavier or lighter.
    ``kind="rendered"``: two lifts in one trial, the standard (the condition's masses)
    and the comparison (m2 = the level; m1 the standard's mass law, or a constant
    ``m1`` in kg) rendered by the rig in an order drawn from the seed; the subject says
    which lift felt heavier. Its levels are a range (``min_kg``, ``max_kg``) or a list
    (``levels_kg``). The rig must render every comparison: the sampled resistance is
    stable only while ``dt · mu · m2 · g / (m1 · v_eps) < 2.785`` (docs/sim_backend.md),
    so m1 must stay well above the heaviest level (at the defaults, m1 > 3.5 · m2);
    a passive weight of a few grams (m1 = m2) cannot be rendered.
    """

    model_config = _MODEL

    kind: Literal["reference", "rendered"]
    references_kg: tuple[Kg, ...] | None = Field(default=None, min_length=2, max_length=26, validate_default=True)
    levels_kg: tuple[Kg, ...] | None = Field(default=None, min_length=2, max_length=200, validate_default=True)
    min_kg: Kg | None = Field(default=None, validate_default=True, description="lightest comparison m2, kg")
    max_kg: Kg | None = Field(default=None, validate_default=True, description="heaviest comparison m2, kg")
    m1: Literal["standard"] | float | None = Field(
        default=None,
        validate_default=True,
        description="the comparison lift's m1: 'standard' (the condition's mass law) or a constant m1 in kg",
    )

    @field_validator("references_kg")
    @classmethod
    def _references_for_reference(cls, value: tuple[float, ...] | None, info: ValidationInfo) -> Any:
        kind = info.data.get("kind")
        if kind == "reference" and value is None:
            raise ValueError("references_kg is required with kind 'reference' (the physical weights, kg)")
        if kind == "rendered" and value is not None:
            raise ValueError(
                "references_kg applies to kind 'reference'; a rendered comparison takes levels_kg or min_kg and max_kg"
            )
        return _distinct("references_kg", value)

    @field_validator("levels_kg")
    @classmethod
    def _levels_for_rendered(cls, value: tuple[float, ...] | None, info: ValidationInfo) -> Any:
        if info.data.get("kind") == "reference" and value is not None:
            raise ValueError("levels_kg applies to kind 'rendered'; reference weights are listed in references_kg")
        return _distinct("levels_kg", value)

    @field_validator("min_kg", "max_kg")
    @classmethod
    def _range_for_rendered(cls, value: float | None, info: ValidationInfo) -> float | None:
        name = info.field_name
        kind = info.data.get("kind")
        if kind == "reference" and value is not None:
            raise ValueError(f"{name} applies to kind 'rendered'; reference weights are listed in references_kg")
        if kind == "rendered" and "levels_kg" in info.data:
            listed = info.data["levels_kg"] is not None
            if listed and value is not None:
                raise ValueError(f"{name} must be null when levels_kg is given (a list or a range, not both)")
            if not listed and value is None:
                raise ValueError(f"{name} is required with kind 'rendered' unless levels_kg lists the levels")
        if name == "max_kg" and value is not None and info.data.get("min_kg") is not None:
            if value <= info.data["min_kg"]:
                raise ValueError(f"max_kg must be > min_kg ({_num(info.data['min_kg'])} kg)")
        return value

    @field_validator("m1", mode="before")
    @classmethod
    def _m1_for_rendered(cls, value: Any, info: ValidationInfo) -> Any:
        kind = info.data.get("kind")
        if kind == "reference":
            if value is not None:
                raise ValueError("m1 applies to kind 'rendered' (a reference weight is a physical object)")
            return None
        if value is None:
            return "standard" if kind == "rendered" else None
        if value == "standard":
            return value
        if (
            isinstance(value, bool)
            or not isinstance(value, (int, float))
            or not math.isfinite(value)
            or not 0 < value <= 100
        ):
            raise ValueError("m1 must be 'standard' or a mass in kg (> 0 and <= 100)")
        return float(value)

    @property
    def presentation(self) -> Literal["yes_no", "two_interval"]:
        """How :mod:`app.procedures` presents it: one reference after the box, or two lifts."""
        return "yes_no" if self.kind == "reference" else "two_interval"

    def levels(self) -> tuple[float, ...] | None:
        """The listed levels ascending (kg), or ``None`` for a continuous range.

        Returns
        -------
        tuple of float or None
        """
        listed = self.references_kg if self.kind == "reference" else self.levels_kg
        return tuple(sorted(listed)) if listed is not None else None

    def bounds(self) -> tuple[float, float]:
        """The lightest and heaviest level (kg).

        Returns
        -------
        tuple of float
        """
        listed = self.levels()
        if listed is not None:
            return listed[0], listed[-1]
        assert self.min_kg is not None and self.max_kg is not None
        return self.min_kg, self.max_kg

    def labels(self) -> dict[float, str]:
        """Reference mass → the label the subject sees (A, B, … in the order listed); empty if rendered.

        Returns
        -------
        dict of float to str
        """
        if self.references_kg is None:
            return {}
        return {ref: chr(ord("A") + i) for i, ref in enumerate(self.references_kg)}


class StepChange(BaseModel):
    """From ``reversals`` reversals on, a track's steps are its base steps × ``factor``."""

    model_config = _MODEL

    reversals: int = Field(ge=1, le=200)
    factor: float = Field(gt=0, le=1, allow_inf_nan=False)


class StaircaseTrack(BaseModel):
    """One up-down track of a staircase instrument (see :class:`app.procedures.StaircaseParams`)."""

    model_config = _MODEL

    name: str = Field(pattern=TRACK_PATTERN)
    start_kg: Kg = Field(description="first comparison level, kg (on a list: the nearest listed level)")
    step_up: float = Field(gt=0, le=100, allow_inf_nan=False)
    step_down: float = Field(gt=0, le=100, allow_inf_nan=False)
    n_up: int = Field(default=1, ge=1, le=5)
    n_down: int = Field(default=1, ge=1, le=5)
    step_changes: tuple[StepChange, ...] = Field(default=(), max_length=10)
    max_trials: int = Field(default=50, ge=2, le=500)
    max_reversals: int | None = Field(default=None, ge=1, le=200)
    threshold_reversals: int = Field(default=6, ge=1, le=200, validate_default=True)

    @field_validator("step_changes")
    @classmethod
    def _increasing_changes(cls, value: tuple[StepChange, ...]) -> tuple[StepChange, ...]:
        counts = [c.reversals for c in value]
        if counts != sorted(set(counts)):
            raise ValueError("step_changes must be in strictly increasing order of reversals")
        return value

    @field_validator("threshold_reversals")
    @classmethod
    def _threshold_reachable(cls, value: int, info: ValidationInfo) -> int:
        most = info.data.get("max_reversals")
        if most is not None and value > most:
            raise ValueError(f"threshold_reversals must be <= max_reversals ({most}): it averages the last reversals")
        trials = info.data.get("max_trials")
        if trials is not None and value >= trials:
            raise ValueError(
                f"threshold_reversals must be < max_trials ({trials}): a track reverses at most once a trial"
            )
        return value

    @property
    def target(self) -> float:
        """P("comparison heavier") the track converges to (:func:`app.procedures.target_probability`)."""
        return target_probability(self.n_up, self.n_down, self.step_up, self.step_down)


class StaircaseInstrument(BaseModel):
    """Up-down staircases: one track, or several randomly interleaved (e.g. 25 % and 75 %).

    Steps are in kg on the linear scale, in natural-log units on the log scale (0.1 is
    about 10 %), and in list positions (whole numbers) when the comparison lists its
    levels (reference weights, or ``levels_kg``).
    """

    model_config = _MODEL

    comparison: Comparison
    scale: Literal["linear", "log"] = Field(default="linear", validate_default=True)
    tracks: tuple[StaircaseTrack, ...] = Field(min_length=1, max_length=8)

    @field_validator("scale")
    @classmethod
    def _linear_on_a_list(cls, value: str, info: ValidationInfo) -> str:
        comparison = info.data.get("comparison")
        if comparison is not None and comparison.levels() is not None and value != "linear":
            raise ValueError("scale must be 'linear' when the comparison lists its levels (steps count list positions)")
        return value

    @field_validator("tracks")
    @classmethod
    def _tracks_fit_the_comparison(cls, value: tuple[StaircaseTrack, ...], info: ValidationInfo) -> Any:
        names = [t.name for t in value]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise ValueError(f"tracks must have unique names (repeated: {', '.join(dupes)})")
        comparison, scale = info.data.get("comparison"), info.data.get("scale")
        if comparison is None or scale is None:
            return value
        listed = comparison.levels()
        lo, hi = comparison.bounds()
        problems: list[tuple[tuple[str | int, ...], str, Any]] = []
        for i, track in enumerate(value):
            if not lo <= track.start_kg <= hi:
                problems.append(
                    (
                        (i, "start_kg"),
                        f"must lie within the comparison's levels ({_num(lo)} to {_num(hi)} kg)",
                        track.start_kg,
                    )
                )
            for name in ("step_up", "step_down"):
                step = getattr(track, name)
                if listed is not None:
                    if not float(step).is_integer():
                        problems.append(
                            (
                                (i, name),
                                "must be a whole number of list positions (the comparison lists its levels)",
                                step,
                            )
                        )
                    elif step > len(listed) - 1:
                        problems.append(
                            (
                                (i, name),
                                f"must be <= {len(listed) - 1} (list positions; the list has {len(listed)} levels)",
                                step,
                            )
                        )
                elif scale == "log":
                    if step > MAX_LOG_STEP:
                        problems.append(
                            (
                                (i, name),
                                f"must be <= {_plain_num(MAX_LOG_STEP)} (natural-log units on the log scale)",
                                step,
                            )
                        )
                elif step > hi - lo:
                    problems.append(((i, name), f"must be <= {_num(hi - lo)} kg (max_kg - min_kg)", step))
        if problems:
            raise _rule_errors(problems)
        return value

    @property
    def max_trials(self) -> int:
        """Most trials of one condition's run: the tracks' ``max_trials`` summed."""
        return sum(t.max_trials for t in self.tracks)

    def procedure_params(self) -> InterleavedParams:
        """The :mod:`app.procedures` parameters of one condition's run.

        Returns
        -------
        InterleavedParams
            One track per protocol track, same names; ``presentation`` from the comparison.
        """
        listed = self.comparison.levels()
        lo, hi = self.comparison.bounds()
        tracks = tuple(
            (
                t.name,
                StaircaseParams(
                    start=t.start_kg,
                    step_up=t.step_up,
                    step_down=t.step_down,
                    n_up=t.n_up,
                    n_down=t.n_down,
                    step_changes=tuple((c.reversals, c.factor) for c in t.step_changes),
                    scale=self.scale,
                    min_level=None if listed is not None else lo,
                    max_level=None if listed is not None else hi,
                    levels=listed,
                    max_trials=t.max_trials,
                    max_reversals=t.max_reversals,
                    threshold_reversals=t.threshold_reversals,
                ),
            )
            for t in self.tracks
        )
        return InterleavedParams(tracks=tracks, presentation=self.comparison.presentation)


class QuestGrid(BaseModel):
    """Grid values of one QUEST+ parameter: ``points`` values from ``min_kg`` to ``max_kg``."""

    model_config = _MODEL

    min_kg: KgSpread
    max_kg: KgSpread
    points: int = Field(ge=2, le=200)
    spacing: Literal["linear", "log"] = "log"

    @field_validator("max_kg")
    @classmethod
    def _above_min(cls, value: float, info: ValidationInfo) -> float:
        low = info.data.get("min_kg")
        if low is not None and value <= low:
            raise ValueError(f"max_kg must be > min_kg ({_num(low)} kg)")
        return value

    def values(self) -> tuple[float, ...]:
        """The grid, ascending (kg; 12 significant digits).

        Returns
        -------
        tuple of float
        """
        space = np.geomspace if self.spacing == "log" else np.linspace
        return _rounded(space(self.min_kg, self.max_kg, self.points))


class QuestInstrument(BaseModel):
    """QUEST+ over a (PSE, JND, lapse) grid (see :class:`app.procedures.QuestParams`).

    The stimuli are the comparison's listed levels, or ``stimulus_points`` levels over
    its range (``stimulus_spacing``, default log).
    """

    model_config = _MODEL

    comparison: Comparison
    pse: QuestGrid
    jnd: QuestGrid
    lapse: tuple[Annotated[float, Field(ge=0, le=0.2, allow_inf_nan=False)], ...] = Field(
        default=(0.0, 0.02, 0.05), min_length=1, max_length=10
    )
    stimulus_points: int | None = Field(default=None, ge=2, le=200, validate_default=True)
    stimulus_spacing: Literal["linear", "log"] | None = Field(default=None, validate_default=True)
    max_trials: int = Field(default=40, ge=1, le=500)
    min_trials: int = Field(default=10, ge=0, le=500, validate_default=True)
    target_sd_kg: KgSpread | None = None
    entropy_of: Literal["pse", "all"] = "pse"

    @field_validator("lapse")
    @classmethod
    def _distinct_lapses(cls, value: tuple[float, ...]) -> tuple[float, ...]:
        if len(set(value)) != len(value):
            raise ValueError("lapse values must be distinct")
        return value

    @field_validator("stimulus_points", "stimulus_spacing")
    @classmethod
    def _stimuli_over_a_range(cls, value: Any, info: ValidationInfo) -> Any:
        comparison = info.data.get("comparison")
        if comparison is None:
            return value
        if comparison.levels() is not None:
            if value is not None:
                raise ValueError(
                    f"{info.field_name} must be null when the comparison lists its levels (they are the stimuli)"
                )
            return None
        if value is None:
            return 41 if info.field_name == "stimulus_points" else "log"
        return value

    @field_validator("min_trials")
    @classmethod
    def _min_below_max(cls, value: int, info: ValidationInfo) -> int:
        most = info.data.get("max_trials")
        if most is not None and value > most:
            raise ValueError(f"min_trials must be <= max_trials ({most})")
        return value

    @model_validator(mode="after")
    def _table_size(self) -> QuestInstrument:
        cells = len(self.stimuli()) * self.pse.points * self.jnd.points * len(self.lapse)
        if cells > MAX_QUEST_CELLS:
            raise _rule_errors(
                [
                    (
                        (),
                        f"must have at most {MAX_QUEST_CELLS} cells in its table (stimuli × pse.points × jnd.points × lapse values; got {cells})",
                        cells,
                    )
                ]
            )
        return self

    def stimuli(self) -> tuple[float, ...]:
        """The levels it may present, ascending (kg).

        Returns
        -------
        tuple of float
        """
        listed = self.comparison.levels()
        if listed is not None:
            return listed
        assert self.stimulus_points is not None
        space = np.geomspace if self.stimulus_spacing == "log" else np.linspace
        lo, hi = self.comparison.bounds()
        return _rounded(space(lo, hi, self.stimulus_points))

    def procedure_params(self) -> QuestParams:
        """The :mod:`app.procedures` parameters of one condition's run.

        Returns
        -------
        QuestParams
        """
        return QuestParams(
            stimuli=self.stimuli(),
            pse=self.pse.values(),
            jnd=self.jnd.values(),
            lapse=tuple(self.lapse),
            max_trials=self.max_trials,
            min_trials=self.min_trials,
            target_sd=self.target_sd_kg,
            presentation=self.comparison.presentation,
            entropy_of=self.entropy_of,
        )


class LimitsInstrument(BaseModel):
    """The method of limits: ascending and descending series over the comparison's listed levels."""

    model_config = _MODEL

    comparison: Comparison
    series: int = Field(default=4, ge=1, le=50)
    first: Literal["descending", "ascending"] = "descending"
    alternate: bool = True
    allow_same: bool = Field(default=False, validate_default=True)

    @field_validator("comparison")
    @classmethod
    def _listed_levels(cls, value: Comparison) -> Comparison:
        if value.levels() is None:
            raise ValueError(
                "comparison must list its levels for the method of limits (levels_kg, not min_kg and max_kg)"
            )
        return value

    @field_validator("allow_same")
    @classmethod
    def _same_for_reference(cls, value: bool, info: ValidationInfo) -> bool:
        comparison = info.data.get("comparison")
        if value and comparison is not None and comparison.kind == "rendered":
            raise ValueError("allow_same must be false with a rendered comparison (the answer is 'first' or 'second')")
        return value

    @property
    def max_trials(self) -> int:
        """Most trials of one condition's run: every series through every level."""
        levels = self.comparison.levels()
        assert levels is not None
        return self.series * len(levels)

    def procedure_params(self) -> LimitsParams:
        """The :mod:`app.procedures` parameters of one condition's run.

        Returns
        -------
        LimitsParams
        """
        levels = self.comparison.levels()
        assert levels is not None
        return LimitsParams(
            levels=levels,
            series=self.series,
            first=self.first,
            alternate=self.alternate,
            allow_same=self.allow_same,
            presentation=self.comparison.presentation,
        )


AdaptiveInstrument = StaircaseInstrument | QuestInstrument | LimitsInstrument


class Instruments(BaseModel):
    """What the subject answers after each trial; an instrument left out is not used.

    At most one weight instrument: ``weight_estimation`` (the chapter's series or
    constant stimuli within a trial) or one adaptive instrument (``staircase``,
    ``quest``, ``method_of_limits``: one comparison per trial, its level chosen from the
    condition's earlier trials). The adaptive fields are left out of the JSON while
    unset, so a protocol without them keeps its canonical text and hash.
    """

    model_config = _MODEL

    staircase: StaircaseInstrument | None = None
    quest: QuestInstrument | None = Field(default=None, validate_default=True)
    method_of_limits: LimitsInstrument | None = Field(default=None, validate_default=True)
    maneuverability: bool = Field(default=False, validate_default=True, description="5-point scale, −2 … +2")
    performance: PerformanceInstrument | None = Field(default=None, validate_default=True)
    weight_estimation: WeightEstimationInstrument | None = Field(default=None, validate_default=True)

    @field_validator("quest", "method_of_limits")
    @classmethod
    def _one_adaptive(cls, value: Any, info: ValidationInfo) -> Any:
        if value is None:
            return value
        earlier = [m for m in ADAPTIVE_METHODS if m != info.field_name and info.data.get(m) is not None]
        if earlier:
            raise ValueError(
                f"{info.field_name} must be null when {earlier[0]} is set (one adaptive instrument per protocol)"
            )
        return value

    @field_validator("maneuverability", "performance")
    @classmethod
    def _no_rating_of_two_lifts(cls, value: Any, info: ValidationInfo) -> Any:
        adaptive = next((info.data[m] for m in ADAPTIVE_METHODS if info.data.get(m) is not None), None)
        if value and adaptive is not None and adaptive.comparison.kind == "rendered":
            none = "false" if info.field_name == "maneuverability" else "null"
            raise ValueError(
                f"{info.field_name} must be {none} with a rendered comparison (a trial has two lifts; "
                "the rating would not say which)"
            )
        return value

    @field_validator("weight_estimation")
    @classmethod
    def _one_weight_instrument(cls, value: Any, info: ValidationInfo) -> Any:
        adaptive = next((m for m in ADAPTIVE_METHODS if info.data.get(m) is not None), None)
        if value is not None and adaptive is not None:
            raise ValueError(f"weight_estimation must be null with {adaptive} (one weight instrument per trial)")
        return value

    @model_serializer(mode="wrap")
    def _leave_out_unset_adaptive(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        data = handler(self)
        for name in ADAPTIVE_METHODS:
            if data.get(name) is None:
                data.pop(name, None)
        return data

    @property
    def adaptive(self) -> AdaptiveInstrument | None:
        """The adaptive instrument, or ``None``."""
        return next((getattr(self, m) for m in ADAPTIVE_METHODS if getattr(self, m) is not None), None)

    @property
    def adaptive_method(self) -> Literal["staircase", "quest", "method_of_limits"] | None:
        """The adaptive instrument's field name, or ``None``."""
        return next((m for m in ADAPTIVE_METHODS if getattr(self, m) is not None), None)  # type: ignore[return-value]

    @property
    def slots_per_condition(self) -> int:
        """Schedule slots each condition needs per repetition: 1, or the adaptive run's most trials."""
        adaptive = self.adaptive
        return 1 if adaptive is None else adaptive.max_trials


# --- optimization of the assist --------------------------------------------------------

#: The parameters an optimize protocol can search, in this order: (name in a point, spec
#: field, lowest, highest). The bounds are those of the mass conditions' fields.
OPTIMIZE_PARAMETERS: tuple[tuple[str, str, float, float], ...] = (
    ("m1", "m1_kg", 0.001, 100.0),
    ("m2", "m2_kg", 0.001, 100.0),
    ("amplitude", "amplitude_kg", 0.001, 100.0),
    ("rate", "rate_per_s", 0.001, 1000.0),
    ("floor", "floor_kg", 0.001, 100.0),
)
_LAW_PARAMETERS = {"constant": ("m1", "m2"), "exponential": ("amplitude", "rate", "floor", "m2")}

#: A searched parameter: a range ``[low, high]`` or a fixed value.
RangeOrValue = tuple[float, float] | float


class OptimizeObjective(BaseModel):
    """The weights of the objective's terms (docs/optimize.md, "The objective").

    Ratings count as benefits (higher is better), the measured metrics as costs (lower
    is better); each term is mapped onto [0, 1] and the objective is their weighted mean.
    """

    model_config = _MODEL

    maneuverability: float = Field(default=0.0, ge=0, le=100, allow_inf_nan=False)
    performance: dict[Annotated[str, Field(pattern=CRITERION_PATTERN)], float] = Field(default_factory=dict)
    peak_load_force: float = Field(default=0.0, ge=0, le=100, allow_inf_nan=False)
    peak_acceleration: float = Field(default=0.0, ge=0, le=100, allow_inf_nan=False)

    @field_validator("performance")
    @classmethod
    def _performance_weights(cls, value: dict[str, float]) -> dict[str, float]:
        for criterion, weight in value.items():
            if not (isinstance(weight, (int, float)) and math.isfinite(weight) and 0 <= weight <= 100):
                raise ValueError(f"the weight of {criterion!r} must be a number in 0..100")
        return value

    @model_validator(mode="after")
    def _some_weight(self) -> OptimizeObjective:
        if self.total_weight <= 0:
            raise ValueError("objective needs at least one weight > 0")
        return self

    @property
    def total_weight(self) -> float:
        """The sum of the weights (> 0)."""
        return self.maneuverability + sum(self.performance.values()) + self.peak_load_force + self.peak_acceleration


class OptimizeConfirmation(BaseModel):
    """The blinded block after the search: the recommendation against a fixed mass condition."""

    model_config = _MODEL

    repetitions: int = Field(default=3, ge=0, le=10, description="trials of each arm per box size")
    compare_with: str | None = Field(
        default=None, description="name of a mass condition of mass_conditions (default: the first)"
    )


class OptimizeSpec(BaseModel):
    """Human-in-the-loop optimization of the assist: a search space, a budget, an objective.

    Each box size is optimized separately: ``budget`` search trials (the first
    ``initial`` space-filling, the rest proposed by a Gaussian-process model of the
    objective), then the confirmation block. ``law="constant"`` searches ``m1_kg`` and
    ``m2_kg``; ``"exponential"`` searches the law m1(t) = floor + amplitude·e^(−rate·t)
    (``ExponentialMass`` with ``final`` = floor) and ``m2_kg``. Each is a range
    ``[low, high]`` or a fixed number; at least one is a range. docs/optimize.md.
    """

    model_config = _MODEL

    law: Literal["constant", "exponential"]
    m1_kg: RangeOrValue | None = Field(default=None, validate_default=True)
    m2_kg: RangeOrValue = 0.03
    amplitude_kg: RangeOrValue | None = Field(default=None, validate_default=True)
    rate_per_s: RangeOrValue | None = Field(default=None, validate_default=True)
    floor_kg: RangeOrValue | None = Field(default=None, validate_default=True)
    threshold_m_s: Annotated[float, _at_least(1e-4)] = Field(
        default=0.01, gt=0, le=10, allow_inf_nan=False, description="|vc| that starts the decay, m/s"
    )
    budget: int = Field(default=20, ge=4, le=100, description="search trials per box size")
    initial: int = Field(default=5, ge=1, le=99, description="space-filling first points (< budget)")
    objective: OptimizeObjective
    confirmation: OptimizeConfirmation = OptimizeConfirmation()

    @field_validator("m1_kg", "m2_kg", "amplitude_kg", "rate_per_s", "floor_kg")
    @classmethod
    def _within_bounds(cls, value: Any, info: ValidationInfo) -> Any:
        if value is None:
            return value
        name, _, low, high = next(p for p in OPTIMIZE_PARAMETERS if p[1] == info.field_name)
        unit = "1/s" if name == "rate" else "kg"
        values = value if isinstance(value, tuple) else (value,)
        for v in values:
            if not (math.isfinite(v) and low <= v <= high):
                raise ValueError(
                    f"{info.field_name} must lie in {_plain_num(low)}..{_plain_num(high)} {unit} (got {_num(v)})"
                )
        if isinstance(value, tuple) and not value[0] < value[1]:
            raise ValueError(f"{info.field_name} must be a range [low, high] with low < high")
        return value

    @field_validator("m1_kg", "amplitude_kg", "rate_per_s", "floor_kg")
    @classmethod
    def _fields_of_the_law(cls, value: Any, info: ValidationInfo) -> Any:
        law = info.data.get("law")
        if law is None:
            return value
        name = next(p[0] for p in OPTIMIZE_PARAMETERS if p[1] == info.field_name)
        if name in _LAW_PARAMETERS[law] and value is None:
            raise ValueError(f"{info.field_name} is required with law {law!r} (a range or a fixed value)")
        if name not in _LAW_PARAMETERS[law] and value is not None:
            raise ValueError(f"{info.field_name} must be null with law {law!r}")
        return value

    @field_validator("initial")
    @classmethod
    def _initial_below_budget(cls, value: int, info: ValidationInfo) -> int:
        budget = info.data.get("budget")
        if budget is not None and value >= budget:
            raise ValueError(f"initial must be < budget ({budget})")
        return value

    @model_validator(mode="after")
    def _one_range(self) -> OptimizeSpec:
        if not self.ranges:
            raise ValueError("optimize needs at least one parameter given as a range [low, high]")
        return self

    @property
    def parameters(self) -> tuple[str, ...]:
        """The law's parameters, in :data:`OPTIMIZE_PARAMETERS` order."""
        return tuple(p[0] for p in OPTIMIZE_PARAMETERS if p[0] in _LAW_PARAMETERS[self.law])

    def value_of(self, name: str) -> RangeOrValue:
        """A parameter's range or fixed value.

        Parameters
        ----------
        name : str
            ``"m1"``, ``"m2"``, ``"amplitude"``, ``"rate"`` or ``"floor"``.

        Returns
        -------
        tuple of float or float
        """
        field = next(p[1] for p in OPTIMIZE_PARAMETERS if p[0] == name)
        return getattr(self, field)

    @property
    def ranges(self) -> dict[str, tuple[float, float]]:
        """The searched parameters and their ranges, in :data:`OPTIMIZE_PARAMETERS` order."""
        out = {}
        for name in self.parameters:
            value = self.value_of(name)
            if isinstance(value, tuple):
                out[name] = (float(value[0]), float(value[1]))
        return out

    @property
    def fixed(self) -> dict[str, float]:
        """The parameters held fixed and their values."""
        return {n: float(v) for n in self.parameters if not isinstance(v := self.value_of(n), tuple)}

    def centre(self) -> dict[str, float]:
        """Every parameter at the middle of its range (fixed ones at their value).

        Returns
        -------
        dict of str to float
        """
        return {**self.fixed, **{n: (lo + hi) / 2 for n, (lo, hi) in self.ranges.items()}}

    def mass(self, point: dict[str, float]) -> ConstantMass | ExponentialMass:
        """The mass condition a point renders (unlabelled).

        Parameters
        ----------
        point : dict of str to float
            Values of the searched parameters (the fixed ones may be left out).

        Returns
        -------
        ConstantMass or ExponentialMass
        """
        p = {**self.fixed, **{k: float(v) for k, v in point.items()}}
        if self.law == "constant":
            return ConstantMass(m1=p["m1"], m2=p["m2"])
        return ExponentialMass(
            final=p["floor"], amplitude=p["amplitude"], rate=p["rate"], threshold=self.threshold_m_s, m2=p["m2"]
        )

    @property
    def slots_per_box(self) -> int:
        """Search trials plus the confirmation block's two arms, per box size."""
        return self.budget + 2 * self.confirmation.repetitions


OrderMethod = Literal["random", "blocked", "latin_square", "balanced_latin_square", "fixed"]


class Order(BaseModel):
    """How a session's trials are ordered."""

    model_config = _MODEL

    method: OrderMethod = "random"
    block_by: Literal["size", "mass"] | None = Field(default=None, validate_default=True)
    seed: int = Field(default=0, ge=0, lt=2**63, description="the experiment's seed")
    max_run_same_size: int | None = Field(default=None, ge=1, le=MAX_TRIALS)

    @field_validator("block_by")
    @classmethod
    def _block_by_with_blocked(cls, value: str | None, info: ValidationInfo) -> str | None:
        method = info.data.get("method")
        if method == "blocked" and value is None:
            raise ValueError("block_by is required with method 'blocked' ('size' or 'mass')")
        if method is not None and method != "blocked" and value is not None:
            raise ValueError(f"block_by applies only to method 'blocked', not {method!r}")
        return value


class Condition(BaseModel):
    """One condition: a mass condition (set or law) × a box size.

    An optimize protocol adds two pseudo-conditions per box size: ``optimize="search"``
    (key ``optimize|size=<box>``, the search trials) and ``"best"`` (key
    ``optimize-best|size=<box>``, the recommendation's confirmation trials). What they
    render is the trial's stimulus (:class:`app.protocols.OptimizeStimulus`); their
    ``mass`` is only a placeholder, the centre of the search space.
    """

    model_config = _MODEL

    key: str
    index: int
    mass: MassCondition
    box: BoxSize
    optimize: Literal["search", "best"] | None = None

    @property
    def is_optimize(self) -> bool:
        """An optimize pseudo-condition (its masses come from the trial's stimulus)."""
        return self.optimize is not None

    @property
    def mass_law(self) -> Literal["constant", "exponential"]:
        """``"constant"`` or ``"exponential"``."""
        return self.mass.kind

    @property
    def mass_name(self) -> str:
        """The mass condition's name (its label or canonical description)."""
        return self.mass.name

    @property
    def m1_kg(self) -> float:
        """m1 for a constant law, the final m1 for the exponential law (kg)."""
        return self.mass.m1_kg

    @property
    def m2_kg(self) -> float:
        """m2 (kg)."""
        return self.mass.m2

    @property
    def size(self) -> str:
        """The box's name."""
        return self.box.name

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form with the derived fields.

        Returns
        -------
        dict
            ``key, index, mass_law, mass_name, m1_kg, m2_kg, size, mass, box``, and
            ``optimize`` (``"search"`` or ``"best"``) for an optimize pseudo-condition.
        """
        out = {
            "key": self.key,
            "index": self.index,
            "mass_law": self.mass_law,
            "mass_name": self.mass_name,
            "m1_kg": self.m1_kg,
            "m2_kg": self.m2_kg,
            "size": self.size,
            "mass": self.mass.model_dump(mode="json"),
            "box": self.box.model_dump(mode="json"),
        }
        if self.optimize is not None:
            out["optimize"] = self.optimize
        return out


class Protocol(BaseModel):
    """An experiment protocol (schema version 1), shared between labs as a JSON file."""

    model_config = _MODEL

    schema_version: Literal[1] = 1
    title: Name = Field(default="", max_length=200)
    description: Text = Field(default="", max_length=5000)
    mass_conditions: tuple[MassCondition, ...] = Field(min_length=1, max_length=200)
    box_sizes: tuple[BoxSize, ...] = Field(min_length=1, max_length=50)
    # Before repetitions and order: their rules depend on the adaptive instrument.
    instruments: Instruments = Instruments()
    # After the instruments (its weights need theirs), before repetitions and order.
    optimize: OptimizeSpec | None = Field(default=None, validate_default=True)
    repetitions: int = Field(default=1, ge=1, le=50, validate_default=True)
    trial_duration_s: Annotated[float, _at_least(0.1)] = Field(
        default=5.0, gt=0, le=120, allow_inf_nan=False, description="one run, s (each lift of a rendered comparison)"
    )
    rig: RigParameters = RigParameters()
    order: Order = Order()
    consent_required: bool = Field(
        default=True,
        description="false: a person session may start without recorded consent (recorded as waived)",
    )
    fidelity: FidelityLimits = Field(
        default=FidelityLimits(), description="when the stimulus-fidelity check flags a trial"
    )

    @model_serializer(mode="wrap")
    def _leave_out_default_consent(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        # Left out while at their defaults, so every protocol written before the fields
        # keeps its hash.
        data = handler(self)
        if data.get("consent_required") is True:
            data.pop("consent_required")
        if data.get("optimize", 0) is None:
            data.pop("optimize")
        if self.fidelity == FidelityLimits():
            data.pop("fidelity", None)
        return data

    @field_validator("optimize")
    @classmethod
    def _optimize_fits(cls, value: OptimizeSpec | None, info: ValidationInfo) -> OptimizeSpec | None:
        if value is None:
            return value
        instruments = info.data.get("instruments")
        masses = info.data.get("mass_conditions")
        problems: list[tuple[tuple[str | int, ...], str, Any]] = []
        if instruments is not None:
            if instruments.adaptive_method is not None:
                problems.append(
                    (
                        (),
                        f"must be null with instruments.{instruments.adaptive_method} (one search per box size)",
                        value,
                    )
                )
            if instruments.weight_estimation is not None:
                problems.append(
                    (
                        (),
                        "must be null with instruments.weight_estimation (the objective takes ratings and metrics)",
                        value,
                    )
                )
            w = value.objective
            if w.maneuverability > 0 and not instruments.maneuverability:
                problems.append(
                    (
                        ("objective", "maneuverability"),
                        "must be 0 unless instruments.maneuverability is true",
                        w.maneuverability,
                    )
                )
            criteria = instruments.performance.criteria if instruments.performance is not None else ()
            for criterion, weight in w.performance.items():
                if weight > 0 and criterion not in criteria:
                    problems.append(
                        (
                            ("objective", "performance", criterion),
                            "needs the criterion in instruments.performance.criteria",
                            weight,
                        )
                    )
        compare = value.confirmation.compare_with
        if masses is not None and compare is not None and compare not in {m.name for m in masses}:
            names = ", ".join(m.name for m in masses)
            problems.append((("confirmation", "compare_with"), f"must name a mass condition ({names})", compare))
        if problems:
            raise _rule_errors(problems)
        return value

    @field_validator("mass_conditions")
    @classmethod
    def _unique_mass_names(cls, value: tuple[Any, ...]) -> tuple[Any, ...]:
        names = [m.name for m in value]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise ValueError(f"mass condition names must be unique (repeated: {', '.join(dupes)})")
        labels = [m.label for m in value if m.label is not None]
        if len(set(labels)) != len(labels):
            raise ValueError("mass condition labels must be unique")
        return value

    @field_validator("box_sizes")
    @classmethod
    def _unique_size_names(cls, value: tuple[BoxSize, ...]) -> tuple[BoxSize, ...]:
        names = [b.name for b in value]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise ValueError(f"box size names must be unique (repeated: {', '.join(dupes)})")
        return value

    @field_validator("repetitions")
    @classmethod
    def _session_size(cls, value: int, info: ValidationInfo) -> int:
        masses = info.data.get("mass_conditions")
        sizes = info.data.get("box_sizes")
        instruments = info.data.get("instruments")
        method = instruments.adaptive_method if instruments is not None else None
        optimize = info.data.get("optimize")
        if optimize is not None:
            if value != 1:
                raise ValueError("repetitions must be 1 with optimize (the search sets each box size's trials)")
            if sizes is not None and len(sizes) * optimize.slots_per_box > MAX_TRIALS:
                raise ValueError(
                    f"box sizes × (budget + 2 × confirmation repetitions) must be <= {MAX_TRIALS} trials "
                    f"(got {len(sizes) * optimize.slots_per_box})"
                )
            return value
        if method is not None and value != 1:
            raise ValueError(f"repetitions must be 1 with {method} (its procedure sets the trials of each condition)")
        if masses is not None and sizes is not None:
            n = len(masses) * len(sizes)
            if n > MAX_CONDITIONS:
                raise ValueError(f"mass conditions × box sizes must be <= {MAX_CONDITIONS} (got {n})")
            if method is not None:
                per = instruments.slots_per_condition
                if n * per > MAX_TRIALS:
                    raise ValueError(
                        f"mass conditions × box sizes × the most trials of a {method} run ({per}) must be "
                        f"<= {MAX_TRIALS} trials (got {n * per})"
                    )
            elif n * value > MAX_TRIALS:
                raise ValueError(
                    f"mass conditions × box sizes × repetitions must be <= {MAX_TRIALS} trials (got {n * value})"
                )
        return value

    @field_validator("order")
    @classmethod
    def _run_limit_feasible(cls, value: Order, info: ValidationInfo) -> Order:
        masses = info.data.get("mass_conditions")
        sizes = info.data.get("box_sizes")
        reps = info.data.get("repetitions")
        instruments = info.data.get("instruments")
        if info.data.get("optimize") is not None:
            if value.max_run_same_size is not None:
                raise ValueError("max_run_same_size must be null with optimize (each box size's trials are one block)")
            if value.method in ("blocked", "latin_square", "balanced_latin_square"):
                raise ValueError("method must be 'random' or 'fixed' with optimize (the order of the box sizes)")
            return value
        if value.max_run_same_size is None or masses is None or sizes is None or reps is None or instruments is None:
            return value
        reps *= instruments.slots_per_condition
        problem = _run_limit_problem(value, len(masses), [b.name for b in sizes], reps)
        if problem:
            raise ValueError(f"max_run_same_size={value.max_run_same_size} cannot be met: {problem}")
        return value

    # --- derived views -------------------------------------------------------------

    def conditions(self) -> list[Condition]:
        """All conditions in protocol order: mass conditions outer, box sizes inner.

        Returns
        -------
        list of Condition
            ``len(mass_conditions) * len(box_sizes)`` conditions; ``index`` is the
            position in this list, ``key`` e.g. ``"m1=0.5|m2=0.03|size=large"`` or
            ``"law=1.a|size=small"``. An optimize protocol appends, per box size, the
            pseudo-conditions ``optimize|size=<box>`` and ``optimize-best|size=<box>``
            (:class:`Condition`, ``optimize``).
        """
        out = []
        for mass in self.mass_conditions:
            for box in self.box_sizes:
                out.append(Condition(key=f"{mass.key}|size={box.name}", index=len(out), mass=mass, box=box))
        if self.optimize is not None:
            centre = self.optimize.mass(self.optimize.centre())
            for box in self.box_sizes:
                for prefix, kind in (("optimize", "search"), ("optimize-best", "best")):
                    key = f"{prefix}|size={box.name}"
                    out.append(Condition(key=key, index=len(out), mass=centre, box=box, optimize=kind))
        return out

    def condition(self, key: str) -> Condition:
        """The condition with this key.

        Parameters
        ----------
        key : str

        Returns
        -------
        Condition

        Raises
        ------
        KeyError
            No condition has this key.
        """
        for c in self.conditions():
            if c.key == key:
                return c
        raise KeyError(key)

    @property
    def slots_per_condition(self) -> int:
        """Schedule slots of each condition: ``repetitions``, or the adaptive run's most trials.

        An adaptive run may finish before its last slot (a stop on reversals or on the
        posterior SD, a method-of-limits series that stops early); its remaining slots
        are then not run.
        """
        return self.repetitions * self.instruments.slots_per_condition

    @property
    def n_trials(self) -> int:
        """Slots in a session: conditions × :attr:`slots_per_condition` (for an adaptive protocol, the most trials).

        An optimize protocol has ``budget + 2 × confirmation.repetitions`` per box size.
        """
        if self.optimize is not None:
            return len(self.box_sizes) * self.optimize.slots_per_box
        return len(self.mass_conditions) * len(self.box_sizes) * self.slots_per_condition

    @property
    def compare_with(self) -> MassCondition | None:
        """An optimize protocol's fixed mass condition of the confirmation block, else ``None``."""
        if self.optimize is None:
            return None
        name = self.optimize.confirmation.compare_with
        return next((m for m in self.mass_conditions if m.name == name), self.mass_conditions[0])

    def with_seed(self, seed: int) -> Protocol:
        """A validated copy with another experiment seed.

        Parameters
        ----------
        seed : int
            ``0 <= seed < 2**63``.

        Returns
        -------
        Protocol
        """
        data = self.model_dump(mode="json")
        data["order"]["seed"] = seed
        return Protocol.model_validate(data)

    # --- JSON ----------------------------------------------------------------------

    def to_json(self, *, indent: int | None = None) -> str:
        """Canonical JSON: every field (defaults included), keys sorted.

        Parameters
        ----------
        indent : int, optional
            Pretty-print for a file; ``None`` (default) gives the compact form that
            :meth:`sha256` hashes.

        Returns
        -------
        str
        """
        data = self.model_dump(mode="json")
        if indent is None:
            return canonical_json(data)
        return json.dumps(data, sort_keys=True, indent=indent, ensure_ascii=False, allow_nan=False) + "\n"

    @classmethod
    def from_json(cls, text: str | bytes) -> Protocol:
        """Parse and validate a protocol JSON document.

        Parameters
        ----------
        text : str or bytes

        Returns
        -------
        Protocol

        Raises
        ------
        pydantic.ValidationError
            The document is not valid JSON or breaks a rule; each error's ``loc``
            names the field.
        """
        return cls.model_validate_json(text)

    def sha256(self) -> str:
        """SHA-256 (hex) of the compact canonical JSON.

        Returns
        -------
        str
        """
        return hashlib.sha256(self.to_json().encode("utf-8")).hexdigest()


def _run_limit_problem(order: Order, n_masses: int, sizes: list[str], reps: int) -> str | None:
    """Why ``order.max_run_same_size`` cannot be met, or ``None`` if it can."""
    limit = order.max_run_same_size
    assert limit is not None
    n_sizes = len(sizes)
    if order.method == "random":
        counts = {s: n_masses * reps for s in sizes}
        if not run_limit_feasible(counts, limit):
            return f"{n_masses * reps} trials per box size and only {n_sizes} box size(s)"
        return None
    if order.method == "blocked":
        if order.block_by == "size":
            if n_masses * reps > limit:
                return f"blocks by size hold {n_masses * reps} trials of one size"
            return None
        # By mass: each block holds every size `reps` times; with two sizes or more a
        # block can always start with a size other than the one that ended the last.
        if n_sizes == 1 and n_masses * reps > limit:
            return f"one box size and {n_masses * reps} trials"
        return None
    # Deterministic designs: every sequence a subject can get must satisfy the limit.
    n = n_masses * n_sizes
    if order.method == "fixed":
        n_rows, what = 1, "the fixed order"
    elif order.method == "latin_square":
        n_rows, what = n, "row {row} of the latin_square"
    else:
        n_rows, what = williams_rows(n), "row {row} of the balanced_latin_square"

    def row_of(r: int) -> list[int]:
        if order.method == "fixed":
            return list(range(n))
        if order.method == "latin_square":
            return latin_square_row(n, r)
        return williams_square_row(n, r)

    for r in range(n_rows):
        # Two copies of the row show every run, the one across repetitions included.
        labels = [sizes[c % n_sizes] for c in row_of(r)] * min(reps, 2)
        length, label, _ = longest_run(labels)
        if length == len(labels):
            length = n * reps  # one size throughout
        if length > limit:
            return f"{what.format(row=r)} has {length} consecutive trials with size {label!r}"
    return None
