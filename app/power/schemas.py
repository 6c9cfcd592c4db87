"""What a power analysis asks for, and how a run is shown."""

from __future__ import annotations

import datetime as dt
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, field_validator

#: Subjects per study: an analysis needs two; more than this is no longer a plan for a lab.
MIN_SUBJECTS, MAX_SUBJECTS = 2, 500
MAX_SAMPLE_SIZES = 12
MAX_STUDIES = 100_000
DEFAULT_SUBJECTS = (6, 10, 20, 30)


class PowerCreate(BaseModel):
    """A power analysis to run: sample sizes, simulated studies per size, alpha, seed."""

    model_config = ConfigDict(extra="forbid")

    subjects: list[int] = Field(default=list(DEFAULT_SUBJECTS), min_length=1, max_length=MAX_SAMPLE_SIZES)
    studies: int = Field(default=1000, ge=1, le=MAX_STUDIES)
    alpha: float = Field(default=0.05, gt=0, lt=1)
    #: default: the experiment seed (the protocol's ``order.seed``)
    seed: int | None = Field(default=None, ge=0, lt=2**63)
    #: adaptive protocols: the assumed effect, each mass set's PSE (1 + pse_shift) times the last's
    pse_shift: float = Field(default=0.0, gt=-1, le=10, allow_inf_nan=False)

    @field_validator("subjects")
    @classmethod
    def _sizes(cls, value: list[int]) -> list[int]:
        for n in value:
            if not MIN_SUBJECTS <= n <= MAX_SUBJECTS:
                raise ValueError(f"must list sample sizes between {MIN_SUBJECTS} and {MAX_SUBJECTS} (got {n})")
        if len(set(value)) != len(value):
            raise ValueError("must not repeat a sample size")
        return sorted(value)


class PowerRunPublic(BaseModel):
    """A power analysis: its request, its progress (``studies_done`` of ``studies``) and, when
    ``status`` is ``complete``, its result (``assistlab power --json``'s document)."""

    id: int
    experiment_id: int
    status: str
    subjects: list[int]
    studies: int
    alpha: float
    seed: int
    pse_shift: float
    studies_done: int
    seconds_left: float | None
    started_at: dt.datetime
    finished_at: dt.datetime | None
    requested_by: str
    error: str | None
    result: dict[str, Any] | None
    poll: str
