"""Store answers exactly once: idempotency keys, the trial's prompt rules, completion.

The same key and payload again returns the first result; the same key with another
payload is a 422; an answer for a trial that is not awaiting responses is a 409. The
trial row is locked while an answer is checked against the ones before it, so two
answers racing for one prompt cannot both be stored. ``retract_last_answer`` (the
tablet's undo) marks the latest answer of an open trial retracted; its key stays used.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
from dataclasses import dataclass
from typing import Any

from sqlalchemy import bindparam, select
from sqlalchemy.orm import Session

from app.audit import service as audit
from app.db import utcnow
from app.errors import Conflict, Invalid, NotFound
from app.protocols import AnswerRejected, Protocol, trial_complete, validate_answer
from app.responses import adaptive
from app.responses import repository as repo
from app.responses.models import Response, answer_dict
from app.sessions import service as sessions
from app.sessions.models import Trial


@dataclass
class StoredAnswer:
    response: Response
    replayed: bool


@dataclass(frozen=True)
class PreparedAnswer:
    """An answer checked against a trial's prompt rules in a read transaction (`prepare_answer`)."""

    trial_id: int
    digest: str
    protocol: Protocol
    standing: tuple[int, ...]  # ids of the trial's standing answers it was checked against
    completes: bool  # the trial's instruments are done with it


def payload_sha256(answer: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(answer, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def open_responses(db: Session, trial_id: int) -> list[Response]:
    """The trial's answers that stand (not retracted), in the order given."""
    return repo.responses_of_trial(db, trial_id)


_BY_KEY = select(Response).where(
    Response.session_id == bindparam("session_id"), Response.idempotency_key == bindparam("key")
)


def _find_by_key(db: Session, session_id: int, key: str) -> Response | None:
    return db.scalars(_BY_KEY, {"session_id": session_id, "key": key}).first()


def _replay(existing: Response, trial: Trial, digest: str) -> StoredAnswer:
    if existing.payload_sha256 != digest or existing.trial_id != trial.id:
        raise Invalid("Idempotency-Key", "was already used in this session with a different payload")
    return StoredAnswer(existing, replayed=True)


def tap_time(trial: Trial, answered_at: dt.datetime | None, now: dt.datetime) -> dt.datetime:
    """When the answer was given: the tablet's tap time, kept between the end of the
    trial's run and now (a tablet's clock may be off); now when none was sent."""
    if answered_at is None:
        return now
    earliest = trial.ended_at or trial.started_at or now
    # Compared as they come (aware datetimes compare across offsets); converted once in
    # range, so "0001-01-01T00:00+01:00" cannot overflow on the way.
    return min(max(answered_at, earliest), now).astimezone(dt.UTC)


def checks_ahead(db: Session) -> bool:
    """Whether answers are checked in a read transaction before the write turn: on SQLite
    only, where every write takes one turn of the whole database, which the check would
    hold. PostgreSQL's writers wait only for the trial's own row, and a read transaction
    more per answer cost more than it saved there (make bench-load, docs/benchmarks.md)."""
    return db.get_bind().dialect.name == "sqlite"


def prepare_answer(db: Session, trial_id: int, answer: dict[str, Any]) -> PreparedAnswer | None:
    """Check ``answer`` against the trial's prompt rules, in a read transaction before the
    write turn; None when the trial is not open for it or the answer breaks a rule (the
    write then checks again and says why); None where answers are not checked ahead
    (`checks_ahead`)."""
    if not checks_ahead(db):
        return None
    try:
        trial = sessions.trial_to_answer(db, trial_id, for_update=False)
    except NotFound:
        return None
    if trial.state != "awaiting_responses" or trial.superseded:
        return None
    protocol = sessions.protocol_of_session(db, sessions.get_session(db, trial.session_id))
    standing = repo.responses_of_trial(db, trial.id)
    previous = [answer_dict(r) for r in standing]
    try:
        validate_answer(protocol, previous, answer, trial_seed=trial.trial_seed, stimulus=trial.stimulus)
    except AnswerRejected:
        return None
    completes = trial_complete(protocol, [*previous, answer], trial_seed=trial.trial_seed, stimulus=trial.stimulus)
    return PreparedAnswer(trial.id, payload_sha256(answer), protocol, tuple(r.id for r in standing), completes)


def submit_answer(
    db: Session,
    trial_id: int,
    answer: dict[str, Any],
    *,
    key: str,
    actor: str,
    answered_at: dt.datetime | None = None,
    prepared: PreparedAnswer | None = None,
) -> StoredAnswer:
    """Store one answer for a trial, or return the first result for a repeated key.

    ``answered_at``: when the subject gave it (an offline tablet uploads later), see `tap_time`.
    ``prepared``: the check `prepare_answer` made ahead, kept if the trial's standing
    answers have not changed since.
    """
    trial = sessions.trial_to_answer(db, trial_id)
    digest = payload_sha256(answer)
    existing = _find_by_key(db, trial.session_id, key)
    if existing is not None:
        return _replay(existing, trial, digest)
    if trial.state != "awaiting_responses" or trial.superseded:
        state = "superseded" if trial.superseded else trial.state
        raise Conflict(f"trial {trial.id} is not awaiting responses (it is {state})")
    session = None
    if (
        prepared is not None
        and prepared.trial_id == trial.id
        and prepared.digest == digest
        and tuple(repo.standing_ids(db, trial.id)) == prepared.standing
    ):
        protocol, completes = prepared.protocol, prepared.completes
    else:
        session = sessions.get_session(db, trial.session_id, for_update=True)
        protocol = sessions.protocol_of_session(db, session)
        previous = repo.responses_of_trial(db, trial.id)
        try:
            validate_answer(
                protocol,
                [answer_dict(r) for r in previous],
                answer,
                trial_seed=trial.trial_seed,
                stimulus=trial.stimulus,
            )
        except AnswerRejected as exc:
            raise Invalid(exc.field, exc.rule) from exc
        completes = trial_complete(
            protocol,
            [*(answer_dict(r) for r in previous), answer],
            trial_seed=trial.trial_seed,
            stimulus=trial.stimulus,
        )
    now = utcnow()
    row = {
        "session_id": trial.session_id,
        "trial_id": trial.id,
        "idempotency_key": key,
        "payload_sha256": digest,
        "kind": answer["kind"],
        "criterion": answer.get("criterion"),
        "value": answer.get("value", answer.get("value_kg")),
        "reference_kg": answer.get("reference_kg"),
        "judgement": answer.get("judgement", answer.get("heavier")),
        "actor": actor,
        "created_at": now,
        "answered_at": tap_time(trial, answered_at, now),
    }
    # A Core INSERT, not the ORM's flush (a measurable share of the write turn). ON
    # CONFLICT: on PostgreSQL another transaction may have stored the same key since
    # _find_by_key looked (this one then waited for it); on SQLite writers take turns
    # (app.db.WriterGate), so it cannot happen there.
    response_id = repo.insert_response(db, row)
    if response_id is None:
        existing = _find_by_key(db, trial.session_id, key)
        if existing is None:
            raise Conflict("the answer's Idempotency-Key was taken meanwhile; retry the request")
        return _replay(existing, trial, digest)
    response = Response(id=response_id, retracted_at=None, **row)
    audit.record(
        db,
        actor=actor,
        action="response.create",
        entity="response",
        entity_id=response.id,
        after={"trial_id": trial.id, "key": key, **answer, "answered_at": response.answered_at},
    )
    if completes:
        if session is None:
            session = sessions.get_session(db, trial.session_id, for_update=True)
        sessions.complete_trial(db, session, trial)
        db.flush()
        adaptive.close_finished_run(db, protocol, session, trial, actor=actor)
    return StoredAnswer(response, replayed=False)


@dataclass
class ImportedAnswer:
    """An answer of data collected elsewhere, checked by the importer against the protocol."""

    session_id: int
    trial_id: int
    key: str
    answer: dict[str, Any]


def store_imported_answers(db: Session, answers: list[ImportedAnswer], *, actor: str, now: dt.datetime) -> int:
    """Store the answers of imported (complete) trials in one statement.

    One audit event (``response.import``) names the batch: its trials and count.
    """
    n = repo.insert_responses(
        db,
        [
            {
                "session_id": a.session_id,
                "trial_id": a.trial_id,
                "idempotency_key": a.key,
                "payload_sha256": payload_sha256(a.answer),
                "kind": a.answer["kind"],
                "criterion": a.answer.get("criterion"),
                "value": a.answer.get("value", a.answer.get("value_kg")),
                "reference_kg": a.answer.get("reference_kg"),
                "judgement": a.answer.get("judgement", a.answer.get("heavier")),
                "actor": actor,
                "created_at": now,
                "answered_at": now,
            }
            for a in answers
        ],
    )
    if n:
        audit.record(
            db,
            actor=actor,
            action="response.import",
            entity="session",
            entity_id=answers[0].session_id,
            after={"responses": n, "sessions": len({a.session_id for a in answers})},
        )
    return n


def retract_last_answer(db: Session, trial_id: int, actor: str, *, key: str | None = None) -> Response:
    """Undo the latest answer of a trial that is still awaiting responses (the tablet's undo).

    The row is kept with ``retracted_at`` set; ``responses_of_trial`` (and so the prompt
    rules) no longer see it. Its idempotency key stays taken: replaying it returns the
    retracted row, never stores the answer again, so a new answer needs a new key.

    With ``key`` the call is safe to retry: it retracts that answer only if it is the
    latest one, and returns it unchanged if it is already retracted. 409 when the trial
    is not awaiting responses, has no answer to undo, or ``key`` is not the latest.
    """
    trial = sessions.get_trial(db, trial_id, for_update=True)
    if key is not None:
        target = _find_by_key(db, trial.session_id, key)
        if target is None or target.trial_id != trial.id:
            raise NotFound(f"no answer with this Idempotency-Key in trial {trial.id}")
        if target.retracted_at is not None:
            return target
    if trial.state != "awaiting_responses" or trial.superseded:
        state = "superseded" if trial.superseded else trial.state
        raise Conflict(f"trial {trial.id} is not awaiting responses (it is {state}); its answers are final")
    previous = repo.responses_of_trial(db, trial.id)
    if not previous:
        raise Conflict(f"trial {trial.id} has no answer to undo")
    last = previous[-1]
    if key is not None and last.idempotency_key != key:
        raise Conflict("only the latest answer of the trial can be undone")
    last.retracted_at = utcnow()
    db.flush()
    audit.record(
        db,
        actor=actor,
        action="response.retract",
        entity="response",
        entity_id=last.id,
        before={"retracted_at": None},
        after={"trial_id": trial.id, "key": last.idempotency_key, "retracted_at": last.retracted_at},
    )
    return last
