"""JSON API of experiments and presets."""

from __future__ import annotations

import json

from fastapi import Response, UploadFile, status

from app.auth.deps import CurrentPrincipal
from app.deps import DbSession, EntityId, make_router
from app.errors import Invalid
from app.experiments import service
from app.experiments.schemas import ExperimentCreate, ExperimentPublic, ExperimentUpdate, PresetPublic

router = make_router(prefix="/api/v1", tags=["experiments"])


@router.get("/presets", response_model=list[PresetPublic])
def list_presets(principal: CurrentPrincipal) -> list[PresetPublic]:
    return service.list_presets()


@router.get("/experiments", response_model=list[ExperimentPublic])
def list_experiments(db: DbSession, principal: CurrentPrincipal) -> list[ExperimentPublic]:
    return service.list_experiments(db)


@router.post("/experiments", response_model=ExperimentPublic, status_code=status.HTTP_201_CREATED)
def create_experiment(data: ExperimentCreate, db: DbSession, principal: CurrentPrincipal) -> ExperimentPublic:
    experiment = service.create_experiment(db, data, actor=principal.actor)
    return service.public(db, experiment)


@router.get("/experiments/{experiment_id}", response_model=ExperimentPublic)
def get_experiment(experiment_id: EntityId, db: DbSession, principal: CurrentPrincipal) -> ExperimentPublic:
    return service.public(db, service.get_experiment(db, experiment_id))


@router.patch("/experiments/{experiment_id}", response_model=ExperimentPublic)
def update_experiment(
    experiment_id: EntityId, data: ExperimentUpdate, db: DbSession, principal: CurrentPrincipal
) -> ExperimentPublic:
    experiment = service.update_experiment(db, experiment_id, data, actor=principal.actor)
    return service.public(db, experiment)


@router.delete("/experiments/{experiment_id}", status_code=status.HTTP_204_NO_CONTENT)
def delete_experiment(experiment_id: EntityId, db: DbSession, principal: CurrentPrincipal) -> Response:
    service.delete_experiment(db, experiment_id, actor=principal.actor)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.get(
    "/experiments/{experiment_id}/protocol",
    response_class=Response,
    responses={200: {"content": {"application/json": {}}, "description": "the protocol as a JSON file"}},
)
def export_protocol(experiment_id: EntityId, db: DbSession, principal: CurrentPrincipal) -> Response:
    experiment = service.get_experiment(db, experiment_id)
    protocol = service.Protocol.model_validate(experiment.protocol)
    filename = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in experiment.name) + ".protocol.json"
    return Response(
        protocol.to_json(indent=2),
        media_type="application/json",
        headers={"Content-Disposition": f'attachment; filename="{filename}"'},
    )


@router.post("/protocols/validate", response_model=dict)
async def validate_protocol_file(file: UploadFile, principal: CurrentPrincipal) -> dict:
    """Validate an uploaded protocol file; returns it in canonical form (422 names the field)."""
    raw = await file.read(1_000_001)
    if len(raw) > 1_000_000:
        raise Invalid("file", "must be at most 1 MB")
    try:
        json.loads(raw)
    except RecursionError as exc:
        raise Invalid("file", "is nested too deeply to be a protocol") from exc
    except (ValueError, UnicodeDecodeError) as exc:
        raise Invalid("file", f"is not valid JSON ({exc})") from exc
    return json.loads(service.parse_protocol_file(raw).to_json())
