"""Rules of experiments: unique names, presets, the status lifecycle, the frozen protocol."""

from __future__ import annotations

import secrets
from typing import Any

from sqlalchemy.orm import Session

from app.audit import service as audit
from app.errors import Conflict, Invalid, NotFound
from app.experiments import members
from app.experiments import repository as repo
from app.experiments.models import IMPORTING, Experiment
from app.experiments.schemas import ExperimentCreate, ExperimentPublic, ExperimentUpdate, PresetPublic
from app.protocols import PRESETS, Protocol, UnknownPreset, get_preset
from sim_backend.rig_calibration import RigProfile

# Allowed status moves; a session's creation moves draft → active by itself.
_TRANSITIONS = {("draft", "active"), ("active", "closed"), ("draft", "closed")}


def _snapshot(e: Experiment) -> dict[str, Any]:
    return {
        "name": e.name,
        "description": e.description,
        "status": e.status,
        "protocol_sha256": e.protocol_sha256,
        "preset": e.preset,
        "rig_profile": e.rig_profile,
    }


def to_public(e: Experiment, counts: tuple[int, int] = (0, 0), role: str | None = None) -> ExperimentPublic:
    protocol = Protocol.model_validate(e.protocol)
    return ExperimentPublic(
        id=e.id,
        name=e.name,
        description=e.description,
        preset=e.preset,
        status=e.status,
        protocol=e.protocol,
        protocol_sha256=e.protocol_sha256,
        rig_profile=e.rig_profile,
        n_conditions=len(protocol.conditions()),
        n_trials_per_session=protocol.n_trials,
        sessions_total=counts[0],
        sessions_complete=counts[1],
        created_by=e.created_by,
        created_at=e.created_at,
        updated_at=e.updated_at,
        role=role,
    )


def list_presets() -> list[PresetPublic]:
    out = []
    for name in sorted(PRESETS):
        protocol = get_preset(name)
        out.append(
            PresetPublic(
                name=name,
                title=protocol.title,
                description=protocol.description,
                n_conditions=len(protocol.conditions()),
                protocol=protocol.model_dump(mode="json"),
            )
        )
    return out


def get_experiment(db: Session, experiment_id: int, *, for_update: bool = False) -> Experiment:
    experiment = repo.get(db, experiment_id, for_update=for_update)
    if experiment is None or experiment.status == IMPORTING:
        raise NotFound(f"experiment {experiment_id} not found")
    return experiment


# Parsed protocols by their SHA-256: a protocol is frozen once the experiment has
# sessions, and every answer and trial run needs it; parsing its JSON each time was a
# measurable share of an answer's cost (docs/reliability.md). Bounded; models are frozen.
_PROTOCOL_CACHE: dict[str, Protocol] = {}
_PROTOCOL_CACHE_SIZE = 128


def parsed_protocol(experiment: Experiment) -> Protocol:
    """The protocol of a loaded experiment, parsed once per distinct protocol."""
    protocol = _PROTOCOL_CACHE.get(experiment.protocol_sha256)
    if protocol is None:
        protocol = Protocol.model_validate(experiment.protocol)
        if len(_PROTOCOL_CACHE) >= _PROTOCOL_CACHE_SIZE:
            _PROTOCOL_CACHE.clear()
        _PROTOCOL_CACHE[experiment.protocol_sha256] = protocol
    return protocol


def protocol_of(db: Session, experiment_id: int) -> Protocol:
    """The experiment's protocol without loading its row when it is cached (by SHA-256)."""
    sha = repo.protocol_sha256(db, experiment_id)
    if sha is None:
        raise NotFound(f"experiment {experiment_id} not found")
    cached = _PROTOCOL_CACHE.get(sha)
    return cached if cached is not None else parsed_protocol(get_experiment(db, experiment_id))


def public(db: Session, experiment: Experiment, role: str | None = None) -> ExperimentPublic:
    """The experiment's JSON; ``role`` is the caller's (an admin's is ``admin``)."""
    return to_public(experiment, repo.session_counts(db, [experiment.id]).get(experiment.id, (0, 0)), role)


def list_experiments(db: Session, *, user_id: int | None, admin: bool) -> list[ExperimentPublic]:
    """The experiments the caller may see: an admin every one, anyone else those they are a member of."""
    if admin:
        rows = [(e, "admin") for e in repo.list_all(db)]
    elif user_id is None:
        rows = []
    else:
        rows = repo.list_for_user(db, user_id)
    counts = repo.session_counts(db, [e.id for e, _ in rows])
    return [to_public(e, counts.get(e.id, (0, 0)), role) for e, role in rows]


def _check_name_free(db: Session, name: str, *, except_id: int | None = None) -> None:
    existing = repo.get_by_name(db, name)
    if existing is not None and existing.id != except_id:
        raise Conflict(f"an experiment named {name!r} already exists", field="name")


def _validate_rig_profile(profile: dict[str, Any] | None) -> dict[str, Any] | None:
    if profile is None:
        return None

    try:
        return RigProfile.from_dict(profile).to_dict()
    except (ValueError, TypeError, KeyError) as exc:
        field, sep, rule = str(exc).partition(": ")
        if sep and field.isidentifier():
            raise Invalid(f"rig_profile.{field}", rule) from exc
        raise Invalid("rig_profile", str(exc)) from exc


def create_experiment(db: Session, data: ExperimentCreate, *, actor: str, owner_id: int | None = None) -> Experiment:
    """Create a draft experiment from a preset or a protocol; ``owner_id`` (the creating user) becomes its owner."""
    _check_name_free(db, data.name)
    if data.preset is not None:
        try:
            protocol = get_preset(data.preset)
        except UnknownPreset as exc:
            raise Invalid("preset", f"must be one of {', '.join(sorted(PRESETS))}") from exc
    else:
        protocol = data.protocol
    assert protocol is not None
    if data.seed is not None:
        protocol = protocol.with_seed(data.seed)
    elif data.preset is not None:
        # A preset's seed is 0: without a fresh one, two experiments would give the same
        # subject codes the same orders. A shared protocol file keeps its own seed.
        protocol = protocol.with_seed(secrets.randbits(62))
    experiment = Experiment(
        name=data.name,
        description=data.description or protocol.description,
        protocol=protocol.model_dump(mode="json"),
        protocol_sha256=protocol.sha256(),
        preset=data.preset,
        status="draft",
        created_by=actor,
    )
    db.add(experiment)
    db.flush()
    audit.record(
        db,
        actor=actor,
        action="experiment.create",
        entity="experiment",
        entity_id=experiment.id,
        after=_snapshot(experiment),
    )
    if owner_id is not None:
        members.add(db, experiment.id, owner_id, "owner", actor=actor)
    return experiment


def has_sessions(db: Session, experiment: Experiment) -> bool:
    return repo.session_counts(db, [experiment.id]).get(experiment.id, (0, 0))[0] > 0


def update_experiment(db: Session, experiment_id: int, data: ExperimentUpdate, *, actor: str) -> Experiment:
    """Apply a PATCH; a protocol change after the first session is a 409."""
    experiment = get_experiment(db, experiment_id, for_update=True)
    before = _snapshot(experiment)
    fields = data.model_fields_set
    if "name" in fields and data.name is not None and data.name != experiment.name:
        _check_name_free(db, data.name, except_id=experiment.id)
        experiment.name = data.name
    if "description" in fields and data.description is not None:
        experiment.description = data.description
    if "protocol" in fields and data.protocol is not None:
        if data.protocol.sha256() != experiment.protocol_sha256:
            if has_sessions(db, experiment):
                raise Conflict("the protocol is frozen: this experiment already has sessions", field="protocol")
            if experiment.status == "closed":
                raise Conflict("the experiment is closed", field="protocol")
            experiment.protocol = data.protocol.model_dump(mode="json")
            experiment.protocol_sha256 = data.protocol.sha256()
    if "rig_profile" in fields:
        experiment.rig_profile = _validate_rig_profile(data.rig_profile)
    if "status" in fields and data.status is not None and data.status != experiment.status:
        if (experiment.status, data.status) not in _TRANSITIONS:
            raise Conflict(f"status cannot change from {experiment.status} to {data.status}", field="status")
        experiment.status = data.status
    after = _snapshot(experiment)
    if after != before:
        db.flush()
        audit.record(
            db,
            actor=actor,
            action="experiment.update",
            entity="experiment",
            entity_id=experiment.id,
            before=before,
            after=after,
        )
    return experiment


def delete_experiment(db: Session, experiment_id: int, *, actor: str) -> None:
    """Delete an experiment that has no sessions (data once collected is never deleted here)."""
    experiment = get_experiment(db, experiment_id, for_update=True)
    if has_sessions(db, experiment):
        raise Conflict("an experiment with sessions cannot be deleted; close it instead")
    before = _snapshot(experiment)
    db.delete(experiment)
    db.flush()
    audit.record(
        db, actor=actor, action="experiment.delete", entity="experiment", entity_id=experiment_id, before=before
    )


def create_holding_experiment(db: Session, protocol: Protocol, *, actor: str) -> Experiment:
    """The experiment an import stages its sessions under until it is published (status
    ``importing``: no list shows it, `get_experiment` does not find it)."""
    experiment = Experiment(
        name=f"importing {secrets.token_hex(8)}",
        description="Sessions of an import under way.",
        protocol=protocol.model_dump(mode="json"),
        protocol_sha256=protocol.sha256(),
        status=IMPORTING,
        created_by=actor,
    )
    db.add(experiment)
    db.flush()
    audit.record(
        db,
        actor=actor,
        action="experiment.import_staging",
        entity="experiment",
        entity_id=experiment.id,
        after={"name": experiment.name, "status": IMPORTING},
    )
    return experiment


def delete_holding_experiment(db: Session, experiment_id: int, *, actor: str) -> None:
    """Delete an import's holding experiment once its sessions have moved on or been discarded."""
    experiment = repo.get(db, experiment_id, for_update=True)
    if experiment is None:
        return
    if experiment.status != IMPORTING or has_sessions(db, experiment):
        raise Conflict(f"experiment {experiment_id} is not an empty import holding experiment")
    db.delete(experiment)
    db.flush()
    audit.record(db, actor=actor, action="experiment.delete", entity="experiment", entity_id=experiment_id)


def parse_protocol_file(text: str | bytes) -> Protocol:
    """Validate an uploaded protocol JSON file (errors re-raised as pydantic's)."""
    return Protocol.from_json(text)
