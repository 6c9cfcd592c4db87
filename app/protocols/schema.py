"""The versioned experiment protocol: masses, boxes, rig, instruments and order."""

from __future__ import annotations

import hashlib
import json
import math
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    ValidationError,
    ValidationInfo,
    field_validator,
)
from pydantic_core import PydanticCustomError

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
    "Instruments",
    "Order",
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


class Instruments(BaseModel):
    """What the subject answers after each trial; an instrument left out is not used."""

    model_config = _MODEL

    maneuverability: bool = Field(default=False, description="5-point scale, −2 … +2")
    performance: PerformanceInstrument | None = None
    weight_estimation: WeightEstimationInstrument | None = None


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
    """One condition: a mass condition (set or law) × a box size."""

    model_config = _MODEL

    key: str
    index: int
    mass: MassCondition
    box: BoxSize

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
            ``key, index, mass_law, mass_name, m1_kg, m2_kg, size, mass, box``.
        """
        return {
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


class Protocol(BaseModel):
    """An experiment protocol (schema version 1), shared between labs as a JSON file."""

    model_config = _MODEL

    schema_version: Literal[1] = 1
    title: Name = Field(default="", max_length=200)
    description: Text = Field(default="", max_length=5000)
    mass_conditions: tuple[MassCondition, ...] = Field(min_length=1, max_length=200)
    box_sizes: tuple[BoxSize, ...] = Field(min_length=1, max_length=50)
    repetitions: int = Field(default=1, ge=1, le=50, validate_default=True)
    trial_duration_s: Annotated[float, _at_least(0.1)] = Field(default=5.0, gt=0, le=120, allow_inf_nan=False)
    rig: RigParameters = RigParameters()
    instruments: Instruments = Instruments()
    order: Order = Order()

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
        if masses is not None and sizes is not None:
            n = len(masses) * len(sizes)
            if n > MAX_CONDITIONS:
                raise ValueError(f"mass conditions × box sizes must be <= {MAX_CONDITIONS} (got {n})")
            if n * value > MAX_TRIALS:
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
        if value.max_run_same_size is None or masses is None or sizes is None or reps is None:
            return value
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
            ``"law=1.a|size=small"``.
        """
        out = []
        for mass in self.mass_conditions:
            for box in self.box_sizes:
                out.append(Condition(key=f"{mass.key}|size={box.name}", index=len(out), mass=mass, box=box))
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
    def n_trials(self) -> int:
        """Trials in a session: conditions × repetitions."""
        return len(self.mass_conditions) * len(self.box_sizes) * self.repetitions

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
