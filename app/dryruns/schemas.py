"""API schemas of dry runs: how many virtual subjects, and how far their sessions are."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

MAX_DRY_RUN_SUBJECTS = 50


class DryRunCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    subjects: int = Field(
        default=1, ge=1, le=MAX_DRY_RUN_SUBJECTS, description="virtual subjects, each a session of its own"
    )


class DryRunSession(BaseModel):
    id: int
    subject_code: str
    status: str
    slots_complete: int
    n_slots: int


class DryRunsPublic(BaseModel):
    """The dry-run sessions asked about; ``complete`` once every one is complete (or abandoned)."""

    experiment_id: int
    sessions: list[DryRunSession]
    done: int = Field(description="sessions complete or abandoned")
    total: int
    complete: bool
    poll: str = Field(description="where to ask again")
