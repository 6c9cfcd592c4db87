"""JSON API of experiments and presets."""

from __future__ import annotations

import json

from fastapi import Response, UploadFile, status

from app.auth.access import ExperimentOwner, ExperimentViewer
from app.auth.deps import CurrentPrincipal
from app.deps import DbSession, EntityId, make_router
from app.errors import Invalid
from app.experiments import members, service
from app.experiments.schemas import (
    ExperimentCreate,
    ExperimentPublic,
    ExperimentUpdate,
    MemberCreate,
    MemberPublic,
    MemberUpdate,
    PresetPublic,
)

router = make_router(prefix="/api/v1", tags=["experiments"])


@router.get("/presets", response_model=list[PresetPublic])
def list_presets(principal: CurrentPrincipal) -> list[PresetPublic]:
    return service.list_presets()


@router.get("/experiments", response_model=list[ExperimentPublic])
def list_experiments(db: DbSession, principal: CurrentPrincipal) -> list[ExperimentPublic]:
    """The experiments the caller is a member of (an admin: all)."""
    assert principal.user is not None
    return service.list_experiments(db, user_id=principal.user.id, admin=principal.is_admin)


@router.post("/experiments", response_model=ExperimentPublic, status_code=status.HTTP_201_CREATED)
def create_experiment(data: ExperimentCreate, db: DbSession, principal: CurrentPrincipal) -> ExperimentPublic:
    """Create an experiment; the caller becomes its owner."""
    assert principal.user is not None
    experiment = service.create_experiment(db, data, actor=principal.actor, owner_id=principal.user.id)
    return service.public(db, experiment, "admin" if principal.is_admin else "owner")


@router.get("/experiments/{experiment_id}", response_model=ExperimentPublic)
def get_experiment(experiment: ExperimentViewer, db: DbSession) -> ExperimentPublic:
    return service.public(db, service.get_experiment(db, experiment.experiment_id), experiment.role)


@router.patch("/experiments/{experiment_id}", response_model=ExperimentPublic)
def update_experiment(
    experiment: ExperimentOwner, data: ExperimentUpdate, db: DbSession, principal: CurrentPrincipal
) -> ExperimentPublic:
    updated = service.update_experiment(db, experiment.experiment_id, data, actor=principal.actor)
    return service.public(db, updated, experiment.role)


@router.delete("/experiments/{experiment_id}", status_code=status.HTTP_204_NO_CONTENT)
def delete_experiment(experiment: ExperimentOwner, db: DbSession, principal: CurrentPrincipal) -> Response:
    service.delete_experiment(db, experiment.experiment_id, actor=principal.actor)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.get("/experiments/{experiment_id}/members", response_model=list[MemberPublic])
def list_members(experiment: ExperimentViewer, db: DbSession) -> list[MemberPublic]:
    """Who may see the experiment (viewer), run its sessions (experimenter), change it (owner)."""
    return members.list_members(db, experiment.experiment_id)


@router.post("/experiments/{experiment_id}/members", response_model=MemberPublic, status_code=status.HTTP_201_CREATED)
def add_member(
    experiment: ExperimentOwner, data: MemberCreate, db: DbSession, principal: CurrentPrincipal
) -> MemberPublic:
    """Add a user by username with a role (or change the role of a member)."""
    return members.add_by_username(db, experiment.experiment_id, data.username, data.role, actor=principal.actor)


@router.patch("/experiments/{experiment_id}/members/{user_id}", response_model=MemberPublic)
def change_member(
    experiment: ExperimentOwner, user_id: EntityId, data: MemberUpdate, db: DbSession, principal: CurrentPrincipal
) -> MemberPublic:
    """Change a member's role; the last owner cannot step down (409)."""
    return members.change_role(db, experiment.experiment_id, user_id, data.role, actor=principal.actor)


@router.delete("/experiments/{experiment_id}/members/{user_id}", status_code=status.HTTP_204_NO_CONTENT)
def remove_member(
    experiment: ExperimentOwner, user_id: EntityId, db: DbSession, principal: CurrentPrincipal
) -> Response:
    """Remove a member (at once: their next request is refused); the last owner cannot be removed (409)."""
    members.remove(db, experiment.experiment_id, user_id, actor=principal.actor)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.get(
    "/experiments/{experiment_id}/protocol",
    response_class=Response,
    responses={200: {"content": {"application/json": {}}, "description": "the protocol as a JSON file"}},
)
def export_protocol(grant: ExperimentViewer, db: DbSession) -> Response:
    experiment = service.get_experiment(db, grant.experiment_id)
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
