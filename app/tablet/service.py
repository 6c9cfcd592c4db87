"""Rules of the subject tablet: pairing, the device session, what the tablet may see and answer.

A session's experimenter creates a one-time pairing offer (a url token and a 6-character
code, both stored as SHA-256, valid for ten minutes). The browser that opens the url or
types the code gets a device cookie bound to that session; pairing a new tablet revokes
the earlier ones, so one screen answers for the subject. The tablet sees only the
current prompt plan of its own session, with references by label (never their mass)
and never the condition.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import TypeAdapter
from sqlalchemy.orm import Session

from app.accounts import repository as accounts_repo
from app.audit import service as audit
from app.config import Settings, get_settings
from app.db import utcnow
from app.errors import Conflict, Invalid, NotFound, TooManyRequests, Unauthorized
from app.protocols import Prompt, Protocol, upcoming_prompts
from app.responses import repository as responses_repo
from app.responses import service as responses
from app.responses.schemas import Answer
from app.sessions import live
from app.sessions import repository as session_repo
from app.sessions import service as sessions
from app.sessions.models import ExperimentSession, Trial
from app.tablet import repository as repo
from app.tablet import security
from app.tablet.models import PairingToken, TabletDevice
from app.validation import printable

__all__ = [
    "ONLINE_WINDOW",
    "PAIRING_REJECTED",
    "create_pairing",
    "exchange_code",
    "exchange_token",
    "pairing_settlement",
    "prompt_plan",
    "qr_token_is_live",
    "retract_tablet_answer",
    "submit_tablet_answer",
    "TabletView",
    "render_state",
    "tablet_state",
    "tablet_view",
    "tablet_status",
]

PAIRING_REJECTED = "this pairing code is unknown, expired or already used; ask for a new one"
# A tablet that polled within this window counts as online (it polls at least every 2.5 s
# during a session, every 10 s once it has ended).
ONLINE_WINDOW = dt.timedelta(seconds=15)
# How often the tablet asks for its state: often while a trial is about to end (its prompts
# should appear at once), less while it shows prompts (each answer's reply carries the state).
POLL_WAITING_MS = 1000
POLL_RUNNING_MS = 250  # the tablet's "Go" follows the rig's first samples this closely
POLL_PROMPTS_MS = 2500
POLL_ENDED_MS = 10000
USER_AGENT_MAX = 300
# Wrong codes typed at /pair, per client address, before a pause (the login limits).
_CODE_FAILURE_KEY = "pair-ip:{}"
_ALL_FAILURES_KEY = "pair-all"

_answer_adapter: TypeAdapter = TypeAdapter(Answer)


def _require_open(session: ExperimentSession) -> None:
    if session.status in ("complete", "abandoned"):
        raise Conflict(f"session {session.id} is {session.status}; a tablet can no longer be paired")


# --- pairing -------------------------------------------------------------------------


def create_pairing(
    db: Session, session_id: int, *, actor: str, now: dt.datetime | None = None
) -> tuple[PairingToken, str, str]:
    """A one-time pairing offer for an open session: returns it, the url token and the code.

    The plaintexts are returned once; only their SHA-256 digests are stored.
    """
    session = sessions.get_session(db, session_id)
    _require_open(session)
    now = now or utcnow()
    token = security.new_pairing_token()
    for _ in range(20):
        code = security.new_pairing_code()
        if not repo.code_hash_taken(db, security.token_digest(code)):
            break
    else:  # pragma: no cover - 32**6 codes
        raise Conflict("could not draw an unused pairing code; try again")
    pairing = PairingToken(
        session_id=session.id,
        token_hash=security.token_digest(token),
        code_hash=security.token_digest(code),
        created_at=now,
        expires_at=now + security.PAIRING_TTL,
        created_by=actor,
    )
    db.add(pairing)
    db.flush()
    audit.record(
        db,
        actor=actor,
        action="pairing.create",
        entity="pairing_token",
        entity_id=pairing.id,
        after={"session_id": session.id, "expires_at": pairing.expires_at},
    )
    return pairing, token, code


def _live(pairing: PairingToken | None, now: dt.datetime) -> bool:
    return pairing is not None and pairing.used_at is None and pairing.expires_at > now


def qr_token_is_live(db: Session, session_id: int, token: str) -> bool:
    """Whether ``token`` is an unused, unexpired pairing token of this session (for its QR image)."""
    pairing = repo.pairing_by_token_hash(db, security.token_digest(token))
    return _live(pairing, utcnow()) and pairing is not None and pairing.session_id == session_id


def pairing_settlement(db: Session, session_id: int, pairing_id: int) -> str:
    """``open`` while an offer can still be spent, then ``paired`` or ``expired``."""
    pairing = db.get(PairingToken, pairing_id)
    if pairing is None or pairing.session_id != session_id:
        raise NotFound(f"pairing offer {pairing_id} not found")
    if pairing.used_at is not None:
        return "paired"
    return "open" if pairing.expires_at > utcnow() else "expired"


def _pair(
    db: Session, pairing: PairingToken | None, user_agent: str | None, settings: Settings, now: dt.datetime
) -> tuple[TabletDevice, str]:
    if not _live(pairing, now):
        raise Unauthorized(PAIRING_REJECTED)
    assert pairing is not None
    session = sessions.get_session(db, pairing.session_id)
    if session.status in ("complete", "abandoned"):
        raise Unauthorized(PAIRING_REJECTED)
    pairing.used_at = now
    for old in repo.active_devices(db, session.id, now):
        old.revoked_at = now
        audit.record(
            db,
            actor="system",
            action="tablet.revoke",
            entity="tablet_device",
            entity_id=old.id,
            before={"revoked_at": None},
            after={"revoked_at": now, "reason": "a new tablet was paired"},
        )
    device_token = security.new_device_token()
    device = TabletDevice(
        session_id=session.id,
        token_hash=security.token_digest(device_token),
        pairing_token_id=pairing.id,
        created_at=now,
        expires_at=now + dt.timedelta(hours=settings.session_hours),
        last_seen_at=now,
        user_agent=printable(user_agent, USER_AGENT_MAX),
    )
    db.add(device)
    db.flush()
    audit.record(
        db,
        actor=f"subject-session:{session.id}",
        action="tablet.pair",
        entity="tablet_device",
        entity_id=device.id,
        after={"session_id": session.id, "pairing_token_id": pairing.id, "user_agent": device.user_agent},
    )
    return device, device_token


def _pairing_wait(
    db: Session, address_key: str, settings: Settings, now: dt.datetime, *, everyone: bool = True
) -> None:
    """TooManyRequests while this address (with ``everyone``: or all together) has used up the wrong-code budget."""
    window = dt.timedelta(seconds=settings.login_window_seconds)
    limits = [(address_key, settings.pairing_max_failures, "too many wrong pairing codes; wait a few minutes")]
    if everyone:
        limits.append(
            (_ALL_FAILURES_KEY, settings.pairing_max_failures_global, "too many wrong pairing codes here; wait a while")
        )
    for key, limit, message in limits:
        failures = accounts_repo.failure_times(db, key, now - window)
        if len(failures) >= limit:
            wait = (failures[len(failures) - limit] + window - now).total_seconds()
            raise TooManyRequests(message, retry_after=max(1, int(wait) + 1))


def _spend(
    db: Session,
    pairing: PairingToken | None,
    user_agent: str | None,
    client_ip: str | None,
    settings: Settings,
    now: dt.datetime,
) -> tuple[TabletDevice, str]:
    try:
        return _pair(db, pairing, user_agent, settings, now)
    except Unauthorized:
        accounts_repo.add_failures(db, [_CODE_FAILURE_KEY.format(client_ip or "unknown"), _ALL_FAILURES_KEY], now)
        db.flush()
        raise


def exchange_token(
    db: Session,
    token: str,
    user_agent: str | None,
    client_ip: str | None = None,
    *,
    settings: Settings | None = None,
) -> tuple[TabletDevice, str]:
    """Spend a pairing link's token (posted by the tablet's confirm button): a new device session.

    Counted against the same limits as typed codes; the caller must commit even when
    this raises Unauthorized.
    """
    settings = settings or get_settings()
    now = utcnow()
    # Not the limit of all addresses together: a 256-bit token cannot be guessed, and
    # someone typing wrong codes must not stop the experimenter's links from working.
    _pairing_wait(db, _CODE_FAILURE_KEY.format(client_ip or "unknown"), settings, now, everyone=False)
    pairing = repo.pairing_by_token_hash(db, security.token_digest(token), for_update=True)
    return _spend(db, pairing, user_agent, client_ip, settings, now)


def exchange_code(
    db: Session, typed_code: str, user_agent: str | None, client_ip: str | None, *, settings: Settings | None = None
) -> tuple[TabletDevice, str]:
    """Spend a typed pairing code; wrong codes count per client address and from all addresses together.

    The caller must commit even when this raises Unauthorized (the failure is the record).
    """
    settings = settings or get_settings()
    now = utcnow()
    # Per address: a child may mistype; 10 guesses in 32**6 is still nothing. All together
    # (many addresses guessing at once): 100 a window against a handful of live codes.
    _pairing_wait(db, _CODE_FAILURE_KEY.format(client_ip or "unknown"), settings, now)
    pairing = repo.pairing_by_code_hash(db, security.token_digest(security.normalize_code(typed_code)), for_update=True)
    return _spend(db, pairing, user_agent, client_ip, settings, now)


# --- what the experimenter sees ------------------------------------------------------


def tablet_status(db: Session, session_id: int, *, now: dt.datetime | None = None) -> dict[str, Any]:
    """``{"paired", "online", "last_seen_at"}`` of the session's tablet, for the dashboard."""
    now = now or utcnow()
    devices = repo.active_devices(db, session_id, now)
    if not devices:
        return {"paired": False, "online": False, "last_seen_at": None}
    last_seen = max(d.last_seen_at for d in devices)
    return {"paired": True, "online": now - last_seen <= ONLINE_WINDOW, "last_seen_at": last_seen}


# --- what the tablet sees ------------------------------------------------------------


def _placeholder(prompt: Prompt) -> dict[str, Any]:
    """An answer that lets the plan continue: any rating, 'lighter' down the series."""
    if prompt.kind == "maneuverability":
        return {"kind": "maneuverability", "value": 0}
    if prompt.kind == "performance":
        return {"kind": "performance", "criterion": prompt.criterion, "value": 0}
    if prompt.kind == "interval_judgement":
        return {"kind": "interval_judgement", "heavier": "first"}
    judgement = "lighter" if prompt.method == "descending_series" else "heavier"
    return {"kind": "weight_judgement", "reference_kg": prompt.reference_kg, "judgement": judgement}


def prompt_plan(
    protocol: Protocol, answers: list[dict[str, Any]], *, trial_seed: int, stimulus: dict[str, Any] | None = None
) -> list[dict[str, Any]]:
    """Every prompt still to come in a trial, in order, in the subject's form (no masses).

    Ratings are fixed; a descending series is listed to its end and carries
    ``continue_on: ["lighter"]``: any other judgement stops it (the stop rule of
    ``app.protocols``), so the tablet can go on through the plan without the server.
    An adaptive trial's plan ends with its one comparison (``stimulus``, the trial's):
    the next trial's level needs the server.
    """
    plan: list[dict[str, Any]] = []
    for prompt in upcoming_prompts(protocol, answers, trial_seed=trial_seed, assume=_placeholder, stimulus=stimulus):
        shown = prompt.for_subject()
        if prompt.method == "descending_series":
            shown["continue_on"] = ["lighter"]
        plan.append(shown)
    return plan


def _own_trial(db: Session, session_id: int, trial_id: int) -> Trial:
    """A trial of the tablet's own session; another session's is simply not found."""
    trial = session_repo.get_trial(db, trial_id)
    if trial is None or trial.session_id != session_id:
        raise NotFound(f"trial {trial_id} not found")
    return trial


@dataclass(frozen=True)
class TabletView:
    """What the tablet's screen is made of, as read from the database (`tablet_view`)."""

    session_status: str
    n_slots: int
    trial: Trial | None
    protocol: Protocol | None
    answers: list[dict[str, Any]]
    last_key: str | None
    adaptive: bool = False
    rig_live: bool = False


def tablet_view(db: Session, session_id: int, *, data_dir: Path | None = None) -> TabletView:
    """The rows the tablet's state is computed from: a few reads, no computing (see `render_state`).

    A running trial's ``rig_live`` says whether its rig has sent samples (its live trace in
    ``data_dir``): the tablet's "Go".
    """
    session = sessions.get_session(db, session_id)
    n_slots = len(session.schedule["slots"])
    trial = None if session.status in ("complete", "abandoned") else sessions.current_trial(db, session)
    if trial is None:
        return TabletView(session.status, n_slots, None, None, [], None)
    protocol = sessions.protocol_of_session(db, session)
    adaptive = protocol.instruments.adaptive_method is not None
    if trial.state != "awaiting_responses" or trial.superseded:
        rig_live = trial.state == "running" and live.is_live(data_dir, trial.id)
        return TabletView(session.status, n_slots, trial, None, [], None, adaptive, rig_live)
    stored = responses_repo.responses_of_trial(db, trial.id)
    answers = [responses.answer_dict(r) for r in stored]
    last_key = stored[-1].idempotency_key if stored else None
    return TabletView(session.status, n_slots, trial, protocol, answers, last_key, adaptive)


def render_state(view: TabletView) -> dict[str, Any]:
    """The tablet's view of its session: which screen, the current trial, its remaining prompts.

    ``screen`` is ``waiting`` (between trials), ``prompts``, ``complete`` or
    ``abandoned``. ``adaptive``: each trial's level comes from the server once the
    previous one is answered (the trial count is an upper bound). ``undo`` names the last
    answer of an open trial (its key) and the plan as it was before it, so the tablet can
    undo without a round trip. The plans are the CPU work of a tablet request (linear in
    the trial's prompts): an answer's handler computes them after its transaction has
    committed, outside the write turn.
    """
    state: dict[str, Any] = {
        "session_status": view.session_status,
        "screen": "waiting",
        "trial": None,
        "prompts": [],
        "undo": None,
        "poll_ms": POLL_WAITING_MS,
        "adaptive": False,
    }
    if view.session_status in ("complete", "abandoned"):
        state["screen"] = view.session_status
        state["poll_ms"] = POLL_ENDED_MS
        return state
    trial = view.trial
    if trial is None:
        return state
    state["adaptive"] = view.adaptive
    state["trial"] = {"id": trial.id, "number": trial.slot + 1, "of": view.n_slots, "state": trial.state}
    if trial.state == "running":
        state["poll_ms"] = POLL_RUNNING_MS
        state["trial"]["rig_live"] = view.rig_live
    if view.protocol is None:
        return state
    state["prompts"] = prompt_plan(view.protocol, view.answers, trial_seed=trial.trial_seed, stimulus=trial.stimulus)
    state["screen"] = "prompts" if state["prompts"] else "waiting"
    if state["prompts"]:
        state["poll_ms"] = POLL_PROMPTS_MS
    if view.answers:
        state["undo"] = {
            "key": view.last_key,
            "prompts": prompt_plan(
                view.protocol, view.answers[:-1], trial_seed=trial.trial_seed, stimulus=trial.stimulus
            ),
        }
    return state


def _reference_labels(protocol: Protocol) -> dict[float, str]:
    """Reference mass → label: the weight series', or an adaptive instrument's reference weights."""
    ins = protocol.instruments
    if ins.weight_estimation is not None:
        return ins.weight_estimation.labels()
    if ins.adaptive is not None:
        return ins.adaptive.comparison.labels()
    return {}


def tablet_state(db: Session, session_id: int, *, data_dir: Path | None = None) -> dict[str, Any]:
    """The tablet's state (`render_state` of `tablet_view`)."""
    return render_state(tablet_view(db, session_id, data_dir=data_dir))


def _api_body(protocol: Protocol, body: dict[str, Any]) -> dict[str, Any]:
    """The tablet's answer (references by label) as the JSON API's body (references in kg)."""
    kind = body["kind"]
    if kind == "maneuverability":
        raw = {"kind": kind, "value": body.get("value")}
    elif kind == "performance":
        raw = {"kind": kind, "criterion": body.get("criterion"), "value": body.get("value")}
    elif kind == "interval_judgement":
        raw = {"kind": kind, "heavier": body.get("heavier")}
    else:
        by_label = {label: kg for kg, label in _reference_labels(protocol).items()}
        label = body.get("reference_label")
        if label not in by_label:
            raise Invalid("reference_label", "must be the label of one of the protocol's references")
        raw = {"kind": kind, "reference_kg": by_label[label], "judgement": body.get("judgement")}
    # The API's own validation, so a tablet answer is stored (and hashed) exactly like a scripted one.
    return _answer_adapter.validate_python(raw).model_dump()


def submit_tablet_answer(
    db: Session,
    session_id: int,
    body: dict[str, Any],
    *,
    key: str,
    actor: str,
    read_db: Session | None = None,
) -> responses.StoredAnswer:
    """Store a tablet's answer for a trial of its own session (idempotent by ``key``).

    ``read_db``: a read transaction before ``db``'s write turn, where the answer is
    found and checked (`app.responses.service.prepare_answer`).
    """
    if read_db is not None and not responses.checks_ahead(read_db):
        read_db = None
    reader = db if read_db is None else read_db
    trial = _own_trial(reader, session_id, body["trial_id"])
    protocol = sessions.protocol_of_session(reader, sessions.get_session(reader, session_id))
    answer = _api_body(protocol, body)
    prepared = None if read_db is None else responses.prepare_answer(read_db, trial.id, answer)
    return responses.submit_answer(
        db, trial.id, answer, key=key, actor=actor, answered_at=body.get("answered_at"), prepared=prepared
    )


def retract_tablet_answer(db: Session, session_id: int, trial_id: int, *, key: str, actor: str) -> None:
    """Undo the tablet's last answer (by its key) of an open trial of its own session."""
    trial = _own_trial(db, session_id, trial_id)
    responses.retract_last_answer(db, trial.id, actor, key=key)
