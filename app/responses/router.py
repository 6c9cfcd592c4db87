"""JSON API of responses: ``POST /api/v1/trials/{id}/responses``, stored once per idempotency key."""

from __future__ import annotations

from typing import Annotated

from fastapi import Header, Request, Response, status

from app.auth.access import TrialExperimenter
from app.auth.deps import CurrentPrincipal
from app.deps import DbSession, make_router, read_transaction
from app.responses import service as responses
from app.responses.schemas import IDEMPOTENCY_KEY_PATTERN, Answer
from app.sessions.schemas import ResponsePublic

router = make_router(prefix="/api/v1", tags=["responses"])


@router.post(
    "/trials/{trial_id}/responses",
    response_model=ResponsePublic,
    status_code=status.HTTP_201_CREATED,
    responses={
        200: {"model": ResponsePublic, "description": "replay of an earlier request with the same Idempotency-Key"}
    },
)
def submit_response(
    request: Request,
    trial: TrialExperimenter,
    answer: Answer,
    db: DbSession,
    principal: CurrentPrincipal,
    response: Response,
    idempotency_key: Annotated[str, Header(alias="Idempotency-Key", pattern=IDEMPOTENCY_KEY_PATTERN)],
) -> ResponsePublic:
    assert trial.trial_id is not None
    body = answer.model_dump()
    with read_transaction(request) as read_db:  # the prompt rules are checked outside the write turn
        prepared = responses.prepare_answer(read_db, trial.trial_id, body)
    stored = responses.submit_answer(
        db, trial.trial_id, body, key=idempotency_key, actor=principal.actor, prepared=prepared
    )
    if stored.replayed:
        response.status_code = status.HTTP_200_OK
        response.headers["Idempotent-Replayed"] = "true"
    return ResponsePublic.model_validate(stored.response)
