"""JSON API of exports: ``GET /api/v1/experiments/{id}/export?format=…``, streamed."""

from __future__ import annotations

from fastapi import Query, Request
from fastapi.responses import StreamingResponse

from app.auth.access import ExperimentViewer
from app.deps import DbSession, get_database, make_router
from app.experiments import service as experiments
from app.exports import formats

router = make_router(prefix="/api/v1", tags=["exports"])


@router.get(
    "/experiments/{experiment_id}/export",
    response_class=StreamingResponse,
    responses={
        200: {"content": {t: {} for t in set(formats.MEDIA_TYPES.values())}, "description": "the export file, streamed"}
    },
)
def export_experiment(
    grant: ExperimentViewer,
    request: Request,
    db: DbSession,
    format: formats.ExportFormat = Query(description="long, wide, json, signals or bids"),
    include_notes: bool = Query(False, description="json only: include the subjects' notes"),
    include_pilots: bool = Query(False, description="long, wide and bids: the pilot sessions too"),
) -> StreamingResponse:
    """Stream one export format of an experiment (see the README for the columns)."""
    experiment = experiments.get_experiment(db, grant.experiment_id)
    name = formats.filename(experiment, format)
    body = formats.stream(
        get_database(request), experiment.id, format, include_notes=include_notes, include_pilots=include_pilots
    )
    return StreamingResponse(
        body, media_type=formats.MEDIA_TYPES[format], headers={"Content-Disposition": f'attachment; filename="{name}"'}
    )
