"""JSON API of the tablet: pairing offers and status for the experimenter; state, answers, undo for the tablet."""

from __future__ import annotations

from typing import Annotated

from fastapi import Header, Request, Response, status

from app.auth.access import SessionExperimenter, SessionViewer
from app.auth.deps import CurrentPrincipal, SubjectPrincipal
from app.deps import DbSession, make_router, read_transaction
from app.responses.schemas import IDEMPOTENCY_KEY_PATTERN
from app.sessions import service as sessions
from app.tablet import service
from app.tablet.qr import qr_data_url
from app.tablet.schemas import PairingCreated, TabletAck, TabletAnswer, TabletStatus, TabletUndo

router = make_router(prefix="/api/v1", tags=["tablet"])
tablet_api = make_router(prefix="/tablet/api", tags=["tablet"])


def pairing_offer(request: Request, session_id: int, token: str, code: str, expires_at) -> PairingCreated:
    """The offer as the experimenter gets it. The link is absolute (the host the experimenter
    used) and carries the token in its fragment, which browsers never send: opening it (or
    a chat app's preview of it) spends nothing, the tablet's confirm button posts the
    token, and no request line (so no access log) ever holds it."""
    base = str(request.base_url).rstrip("/")
    link = f"{base}/pair#{token}"
    return PairingCreated(code=code, url=link, expires_at=expires_at, qr_svg=qr_data_url(link))


@router.post("/sessions/{session_id}/pairing", response_model=PairingCreated, status_code=status.HTTP_201_CREATED)
def create_pairing(
    session: SessionExperimenter, request: Request, db: DbSession, principal: CurrentPrincipal
) -> PairingCreated:
    """A one-time pairing offer (10 minutes) for this session's subject tablet."""
    assert session.session_id is not None
    pairing, token, code = service.create_pairing(db, session.session_id, actor=principal.actor)
    return pairing_offer(request, session.session_id, token, code, pairing.expires_at)


@router.get("/sessions/{session_id}/tablet", response_model=TabletStatus)
def tablet_status(session: SessionViewer, db: DbSession) -> TabletStatus:
    """Whether a tablet is paired with the session, online, and when it was last seen."""
    assert session.session_id is not None
    sessions.get_session(db, session.session_id)
    return TabletStatus(**service.tablet_status(db, session.session_id))


@tablet_api.get("/state")
def tablet_state(request: Request, db: DbSession, subject: SubjectPrincipal) -> dict:
    """The paired tablet's screen: waiting, the rig live ("Go"), the remaining prompts of the current trial, or the end."""
    assert subject.subject_session_id is not None
    return service.tablet_state(db, subject.subject_session_id, data_dir=request.app.state.settings.data_dir)


@tablet_api.post("/answers", response_model=TabletAck, status_code=status.HTTP_201_CREATED)
def submit_answer(
    request: Request,
    body: TabletAnswer,
    db: DbSession,
    subject: SubjectPrincipal,
    response: Response,
    idempotency_key: Annotated[str, Header(alias="Idempotency-Key", pattern=IDEMPOTENCY_KEY_PATTERN)],
) -> TabletAck:
    """One answer from the tablet; the same key again returns the first result (200)."""
    assert subject.subject_session_id is not None
    with read_transaction(request) as read_db:  # the answer is checked outside the write turn
        stored = service.submit_tablet_answer(
            db,
            subject.subject_session_id,
            body.model_dump(exclude_none=True),
            key=idempotency_key,
            actor=subject.actor,
            read_db=read_db,
        )
    if stored.replayed:
        response.status_code = status.HTTP_200_OK
        response.headers["Idempotent-Replayed"] = "true"
    retracted = stored.response.retracted_at is not None
    db.commit()  # the request's one transaction ends here; the next screen is read after it
    with read_transaction(request) as read_db:
        view = service.tablet_view(read_db, subject.subject_session_id)
        return TabletAck(replayed=stored.replayed, retracted=retracted, state=service.render_state(view))


@tablet_api.post("/undo", response_model=TabletAck)
def undo(body: TabletUndo, db: DbSession, subject: SubjectPrincipal) -> TabletAck:
    """Undo the trial's last answer (named by its key) while the trial is open; retrying is safe."""
    assert subject.subject_session_id is not None
    service.retract_tablet_answer(db, subject.subject_session_id, body.trial_id, key=body.key, actor=subject.actor)
    view = service.tablet_view(db, subject.subject_session_id)
    db.commit()  # as in submit_answer: the plan is computed after the commit
    return TabletAck(replayed=False, retracted=True, state=service.render_state(view))
