"""API schemas of subjects."""

from __future__ import annotations

import datetime as dt
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from app.validation import Name, Text

SUBJECT_CODE_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,39}$"
Sex = Literal["female", "male", "other", "undisclosed"]
Handedness = Literal["right", "left", "ambidextrous"]


class Consent(BaseModel):
    model_config = ConfigDict(extra="forbid")

    given_at: dt.datetime | None = Field(default=None, description="when consent was given (default: now)")
    by: Name = Field(min_length=1, max_length=120, description="who took the consent")


class SubjectCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    code: str = Field(pattern=SUBJECT_CODE_PATTERN, description="pseudonymous code, e.g. S01")
    age: int | None = Field(default=None, ge=0, le=120)
    sex: Sex | None = None
    handedness: Handedness | None = None
    notes: Text = Field(default="", max_length=2000)
    consent: Consent | None = None


class SubjectUpdate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    code: str | None = Field(default=None, pattern=SUBJECT_CODE_PATTERN)
    age: int | None = Field(default=None, ge=0, le=120)
    sex: Sex | None = None
    handedness: Handedness | None = None
    notes: Text | None = Field(default=None, max_length=2000)
    consent: Consent | None = None


class SubjectPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    code: str
    age: int | None
    sex: str | None
    handedness: str | None
    notes: str | None = Field(description="null where the caller may not read this subject's notes (docs/access.md)")
    consent_at: dt.datetime | None
    consent_by: str | None
    created_at: dt.datetime
    updated_at: dt.datetime
