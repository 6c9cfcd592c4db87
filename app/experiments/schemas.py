"""API schemas of experiments and presets."""

from __future__ import annotations

import datetime as dt
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from app.protocols import Protocol
from app.validation import Name, Text

ExperimentStatus = Literal["draft", "active", "closed"]


class ExperimentCreate(BaseModel):
    """Create from a preset (``{name, preset}``) or a full protocol (``{name, protocol}``)."""

    model_config = ConfigDict(extra="forbid")

    name: Name = Field(min_length=1, max_length=200, pattern=r"^\S(.*\S)?$")
    description: Text = Field(default="", max_length=5000)
    preset: str | None = Field(default=None, max_length=60)
    protocol: Protocol | None = None
    seed: int | None = Field(default=None, ge=0, lt=2**63, description="overrides the protocol's order seed")

    @model_validator(mode="after")
    def _one_source(self) -> ExperimentCreate:
        if (self.preset is None) == (self.protocol is None):
            raise ValueError("give exactly one of preset or protocol")
        return self


class ExperimentUpdate(BaseModel):
    """PATCH: every field optional; the protocol is frozen once a session exists."""

    model_config = ConfigDict(extra="forbid")

    name: Name | None = Field(default=None, min_length=1, max_length=200, pattern=r"^\S(.*\S)?$")
    description: Text | None = Field(default=None, max_length=5000)
    status: ExperimentStatus | None = None
    protocol: Protocol | None = None
    rig_profile: dict[str, Any] | None = None


class ExperimentPublic(BaseModel):
    id: int
    name: str
    description: str
    preset: str | None
    status: ExperimentStatus
    protocol: dict[str, Any]
    protocol_sha256: str
    rig_profile: dict[str, Any] | None
    n_conditions: int
    n_trials_per_session: int
    sessions_total: int
    sessions_complete: int
    created_by: str
    created_at: dt.datetime
    updated_at: dt.datetime
    role: Literal["admin", "owner", "experimenter", "viewer"] | None = Field(
        default=None, description="the caller's role on this experiment (an admin's: admin)"
    )


MemberRole = Literal["viewer", "experimenter", "owner"]


class MemberCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    username: str = Field(min_length=1, max_length=64)
    role: MemberRole = "viewer"


class MemberUpdate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    role: MemberRole


class MemberPublic(BaseModel):
    user_id: int
    username: str
    role: MemberRole
    added_at: dt.datetime
    added_by: str


class PresetPublic(BaseModel):
    name: str
    title: str
    description: str
    n_conditions: int
    protocol: dict[str, Any]
