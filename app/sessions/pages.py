"""Pages of the sessions domain: the session runner, its actions, and the live trace stream."""

from __future__ import annotations

import asyncio
import hashlib
import json
from typing import Annotated

from fastapi import Form, Request
from fastapi.responses import Response, StreamingResponse
from starlette.concurrency import run_in_threadpool

from app.auth.access import PageSessionExperimenter, PageSessionViewer
from app.auth.deps import PageUser
from app.dashboard import views as dashboard
from app.db import Database, after_commit
from app.deps import DbSession, EntityId, make_router, read_transaction
from app.dryruns.service import check_dry_runnable, dry_run_session
from app.errors import Invalid, NotFound
from app.responses import adaptive
from app.sessions import calibration, live, rig, service
from app.sessions.runner import runner_of
from app.sessions.schemas import ForceCalibrationCreate, SessionAbandon, TrialRerun
from app.web.templating import base_context, render, render_block

router = make_router(include_in_schema=False)

TEMPLATE = "sessions/runner.html"
# How often the trace stream looks for new samples and for the end of the run, s.
TRACE_POLL_S = 0.2


def _view(request: Request, db: DbSession, session_id: int) -> dashboard.RunnerView:
    runner = runner_of(request.app)
    return dashboard.runner_view(
        db, session_id, dry_run_active=runner.dry_run_active(session_id), data_dir=request.app.state.settings.data_dir
    )


def _live(request: Request, db: DbSession, session_id: int, *, status_code: int = 200) -> Response:
    """The runner's ``live`` block (what every action and the 1 s poll swap in)."""
    return render(
        request,
        TEMPLATE,
        {"view": _view(request, db, session_id), "digest": ""},
        fragment="live",
        force_fragment=True,
        status_code=status_code,
    )


@router.get("/sessions/{session_id}")
def runner_page(
    request: Request, session_id: EntityId, grant: PageSessionViewer, db: DbSession, v: str = ""
) -> Response:
    """The session runner; for htmx (the 1 s poll) its ``live`` block, or 204 if unchanged.

    The block carries a digest of itself; a poll that sends the same digest gets 204
    (htmx swaps nothing), so a button is never replaced under the pointer.
    """
    view = _view(request, db, session_id)
    context = {"view": view, "digest": ""}
    if request.headers.get("hx-request") == "true":
        digest = hashlib.sha256(
            render_block(TEMPLATE, "live", {**base_context(request), **context}).encode()
        ).hexdigest()[:16]
        if v == digest:
            return Response(status_code=204, headers={"Vary": "HX-Request", "Cache-Control": "no-store"})
        context["digest"] = digest
    return render(request, TEMPLATE, context, fragment="live")


def _trial_of(db: DbSession, session_id: int, trial_id: int):
    trial = service.get_trial(db, trial_id)
    if trial.session_id != session_id:
        raise NotFound(f"trial {trial_id} not found in session {session_id}")
    return trial


@router.post("/sessions/{session_id}/trials/{trial_id}/run")
def run_trial(
    request: Request,
    session_id: EntityId,
    trial_id: EntityId,
    grant: PageSessionExperimenter,
    db: DbSession,
    principal: PageUser,
) -> Response:
    runner = runner_of(request.app)
    with read_transaction(request) as read_db:  # an optimize trial's model fit, outside the write turn
        adaptive.prepare_run(read_db, _trial_of(read_db, session_id, trial_id).id)
    _trial_of(db, session_id, trial_id)
    adaptive.begin_run(db, trial_id, actor=principal.actor)
    after_commit(db, lambda: runner.submit(trial_id))
    return _live(request, db, session_id)


@router.post("/sessions/{session_id}/trials/{trial_id}/rerun")
def rerun_trial(
    request: Request,
    session_id: EntityId,
    trial_id: EntityId,
    grant: PageSessionExperimenter,
    db: DbSession,
    principal: PageUser,
    reason: Annotated[str, Form()] = "",
) -> Response:
    _trial_of(db, session_id, trial_id)
    data = TrialRerun.model_validate({"reason": reason})
    adaptive.rerun_trial(db, trial_id, actor=principal.actor, reason=data.reason)
    return _live(request, db, session_id)


@router.post("/sessions/{session_id}/pause")
def pause(
    request: Request, session_id: EntityId, grant: PageSessionExperimenter, db: DbSession, principal: PageUser
) -> Response:
    service.pause_session(db, session_id, actor=principal.actor)
    return _live(request, db, session_id)


@router.post("/sessions/{session_id}/resume")
def resume(
    request: Request, session_id: EntityId, grant: PageSessionExperimenter, db: DbSession, principal: PageUser
) -> Response:
    service.resume_session(db, session_id, actor=principal.actor)
    return _live(request, db, session_id)


@router.post("/sessions/{session_id}/abandon")
def abandon(
    request: Request,
    session_id: EntityId,
    grant: PageSessionExperimenter,
    db: DbSession,
    principal: PageUser,
    reason: Annotated[str, Form()] = "",
) -> Response:

    if not reason.strip():
        raise Invalid("reason", "is required: say why the session is abandoned")
    data = SessionAbandon.model_validate({"reason": reason.strip()})
    service.abandon_session(db, session_id, actor=principal.actor, reason=data.reason)
    return _live(request, db, session_id)


@router.post("/sessions/{session_id}/force-calibration")
def calibrate_force(
    request: Request,
    session_id: EntityId,
    grant: PageSessionExperimenter,
    db: DbSession,
    principal: PageUser,
    reference_mass_kg: Annotated[str, Form()] = "",
) -> Response:
    """Take a force calibration with the reference weight on the handle (docs/rig.md)."""
    text = reference_mass_kg.strip()
    try:
        mass: float | str | None = float(text) if text else None
    except ValueError:
        mass = text  # refused by the schema, naming the field
    data = ForceCalibrationCreate.model_validate({"reference_mass_kg": mass})
    with read_transaction(request) as read_db:
        setup = calibration.prepare(read_db, session_id, runner_of(request.app).config)
    result = calibration.measure(setup, data.reference_mass_kg)  # the rig works outside any transaction
    calibration.record(db, setup, result, actor=principal.actor)
    return _live(request, db, session_id)


@router.post("/sessions/{session_id}/dry-run")
def dry_run(request: Request, session_id: EntityId, grant: PageSessionExperimenter, db: DbSession) -> Response:
    """Run this virtual session to its end in the background; progress shows in the poll."""

    check_dry_runnable(db, session_id)
    runner = runner_of(request.app)
    after_commit(db, lambda: runner.start_dry_run(session_id, dry_run_session))
    return _live(request, db, session_id)


def _trial_state(database: Database, trial_id: int) -> str:
    with database.unit_of_work(write=False) as db:
        return service.get_trial(db, trial_id).state


def _stored(database: Database, trial_id: int) -> dict:
    with database.unit_of_work(write=False) as db:
        blob, encoding = service.trial_signals(db, trial_id)
    if blob is None or encoding is None:
        return {name: [] for name in live.TRACE_SIGNALS}
    return live.stored_trace(rig.decode_signals(blob, encoding))


@router.get("/sessions/{session_id}/trials/{trial_id}/trace")
def trace_stream(
    request: Request, session_id: EntityId, trial_id: EntityId, grant: PageSessionViewer, db: DbSession
) -> StreamingResponse:
    """Server-sent events: ``chunk`` (decimated samples while the trial runs, from the live-trace
    file any worker writes), then ``final`` (the stored signal, decimated) and ``end``."""
    _trial_of(db, session_id, trial_id)
    database: Database = request.app.state.database
    path = live.live_path(request.app.state.settings.data_dir, trial_id)

    async def events():
        offset = 0
        yield "retry: 3000\n\n"
        while True:
            state = await run_in_threadpool(_trial_state, database, trial_id)
            lines, offset = live.read_from(path, offset)
            for line in lines:
                yield f"event: chunk\ndata: {line}\n\n"
            if state != "running":
                final = await run_in_threadpool(_stored, database, trial_id)
                yield f"event: final\ndata: {json.dumps(final, separators=(',', ':'))}\n\n"
                yield f"event: end\ndata: {json.dumps({'state': state})}\n\n"
                return
            if await request.is_disconnected():
                return
            await asyncio.sleep(TRACE_POLL_S)

    return StreamingResponse(
        events(), media_type="text/event-stream", headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"}
    )
