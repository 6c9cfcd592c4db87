"""API schemas of the tablet: pairing offers, tablet status, the tablet's answers and undo."""

from __future__ import annotations

import datetime as dt
from typing import Literal

from pydantic import AwareDatetime, BaseModel, ConfigDict, Field

_STRICT = ConfigDict(extra="forbid")
TrialId = Field(ge=1, le=2**31 - 1)


class PairingCreated(BaseModel):
    code: str = Field(description="6 characters to type at /pair (no 0/O, 1/I)")
    url: str = Field(
        description="the pairing link: the browser that opens it and confirms pairs (one time); "
        "the token is in the fragment, never sent in a request line"
    )
    expires_at: dt.datetime
    qr_svg: str = Field(
        description="the link as a QR code: an SVG data: URL, for an <img> on the experimenter's screen"
    )


class TabletStatus(BaseModel):
    paired: bool
    online: bool
    last_seen_at: dt.datetime | None


class TabletAnswer(BaseModel):
    """One tap on the tablet, for the trial the tablet was showing; a reference by its label."""

    model_config = _STRICT
    trial_id: int = TrialId
    kind: Literal["maneuverability", "performance", "weight_judgement", "interval_judgement"]
    value: int | None = Field(default=None, ge=-3, le=3)
    criterion: str | None = Field(default=None, min_length=1, max_length=40)
    reference_label: str | None = Field(default=None, pattern=r"^[A-Z]$")
    judgement: Literal["heavier", "same", "lighter"] | None = None
    heavier: Literal["first", "second"] | None = Field(default=None, description="interval_judgement: the heavier lift")
    answered_at: AwareDatetime | None = Field(
        default=None,
        description="when the subject tapped (the tablet's clock, with its offset); kept within the trial's "
        "times: not before its run ended, not after the upload",
    )


class TabletUndo(BaseModel):
    model_config = _STRICT
    trial_id: int = TrialId
    key: str = Field(pattern=r"^[\x21-\x7e]{1,200}$", description="the Idempotency-Key of the answer to undo")


class TabletAck(BaseModel):
    """What the tablet learns from an answer: stored (or replayed), and its fresh state."""

    replayed: bool
    retracted: bool
    state: dict
