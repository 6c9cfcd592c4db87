"""API schemas of responses: one body per instrument, discriminated by ``kind``."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

_STRICT = ConfigDict(extra="forbid")


class ManeuverabilityAnswer(BaseModel):
    model_config = _STRICT
    kind: Literal["maneuverability"]
    value: int = Field(
        ge=-2, le=2, description="5-point scale: +2 very easy & comfortable … −2 very uneasy & uncomfortable"
    )


class PerformanceAnswer(BaseModel):
    model_config = _STRICT
    kind: Literal["performance"]
    criterion: str = Field(min_length=1, max_length=40)
    value: int = Field(ge=-3, le=3, description="7-point scale: +3 best … −3 worst")


class WeightJudgementAnswer(BaseModel):
    model_config = _STRICT
    kind: Literal["weight_judgement"]
    reference_kg: float = Field(gt=0, le=100, allow_inf_nan=False)
    judgement: Literal["heavier", "same", "lighter"] = Field(description="the box compared with the reference")


class WeightEstimateAnswer(BaseModel):
    model_config = _STRICT
    kind: Literal["weight_estimate"]
    value_kg: float = Field(gt=0, le=100, allow_inf_nan=False)


class IntervalJudgementAnswer(BaseModel):
    model_config = _STRICT
    kind: Literal["interval_judgement"]
    heavier: Literal["first", "second"] = Field(description="the lift that felt heavier (rendered comparisons)")


Answer = Annotated[
    ManeuverabilityAnswer | PerformanceAnswer | WeightJudgementAnswer | WeightEstimateAnswer | IntervalJudgementAnswer,
    Field(discriminator="kind"),
]

IDEMPOTENCY_KEY_PATTERN = r"^[\x21-\x7e]{1,200}$"
