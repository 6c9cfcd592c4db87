"""Power analyses of an experiment: start one, follow it, cancel it, read its stored result.

The analysis itself (`app.power.engine`) runs in a background job (`app.power.jobs`) on
Dask (`app.power.cluster`); this module holds the rules and the job's transactions.
"""

from __future__ import annotations

import datetime as dt
import logging
import time
from collections.abc import Callable

from sqlalchemy.orm import Session

from app.audit import service as audit
from app.db import Database, utcnow
from app.errors import Conflict, NotFound
from app.experiments.service import get_experiment, parsed_protocol
from app.power import repository as repo
from app.power.cluster import PowerCancelled, dask_client, run_power
from app.power.engine import ProtocolSimulator
from app.power.models import PowerRun
from app.power.schemas import PowerCreate, PowerRunPublic

log = logging.getLogger("assistlab.power")

#: A running analysis that has not reported for this long was lost (the server stopped).
STALE_AFTER_S = 600.0
#: The job writes its progress (and reads a cancel request) at most this often.
PROGRESS_EVERY_S = 0.5


def poll_url(experiment_id: int) -> str:
    return f"/api/v1/experiments/{experiment_id}/power"


def _stale(run: PowerRun, now: dt.datetime | None = None) -> bool:
    now = now or utcnow()
    return run.status == "running" and (now - run.updated_at).total_seconds() > STALE_AFTER_S


def status_of(run: PowerRun) -> str:
    """The run's status; ``interrupted`` for a running one that stopped reporting."""
    return "interrupted" if _stale(run) else run.status


def seconds_left(run: PowerRun) -> float | None:
    """Time left at the rate since the first studies finished (None before that)."""
    if run.status != "running" or run.first_progress_at is None or run.studies_done <= 0:
        return None
    first = run.first_progress_at
    elapsed = (utcnow() - first).total_seconds()
    # the first report came once the cluster was up; count the rate from the studies done since
    done_since = run.studies_done - run.first_progress_done
    if elapsed <= 0 or done_since <= 0:
        return None
    rate = done_since / elapsed
    return max(0.0, (run.studies - run.studies_done) / rate)


def public(run: PowerRun) -> PowerRunPublic:
    return PowerRunPublic(
        id=run.id,
        experiment_id=run.experiment_id,
        status=status_of(run),
        subjects=list(run.subjects),
        studies=run.studies,
        alpha=run.alpha,
        seed=run.seed,
        pse_shift=run.pse_shift,
        studies_done=run.studies_done,
        seconds_left=seconds_left(run),
        started_at=run.started_at,
        finished_at=run.finished_at,
        requested_by=run.requested_by,
        error=run.error,
        result=run.result if run.status == "complete" else None,
        poll=poll_url(run.experiment_id),
    )


def latest_run(db: Session, experiment_id: int) -> PowerRun:
    """The experiment's newest power analysis (404 naming how to start one if there is none)."""
    get_experiment(db, experiment_id)
    run = repo.latest(db, experiment_id)
    if run is None:
        raise NotFound(
            f"experiment {experiment_id} has no power analysis yet: start one with POST {poll_url(experiment_id)}"
        )
    return run


def find_latest(db: Session, experiment_id: int) -> PowerRun | None:
    return repo.latest(db, experiment_id)


def start_run(db: Session, experiment_id: int, data: PowerCreate, *, actor: str) -> PowerRun:
    """Record a new power analysis; the caller starts its job once this has committed.

    Power is planned before recruiting: only a draft experiment (409 otherwise), and one
    analysis at a time per experiment (409 while one runs).
    """
    experiment = get_experiment(db, experiment_id, for_update=True)
    if experiment.status != "draft":
        raise Conflict(f"experiment {experiment_id} is {experiment.status}: a power analysis plans a draft experiment")
    current = repo.latest(db, experiment_id)
    if current is not None and current.status == "running" and not _stale(current):
        raise Conflict(f"a power analysis of experiment {experiment_id} is running (run {current.id}); cancel it first")
    if current is not None and _stale(current):
        current.status, current.error, current.finished_at = (
            "failed",
            "interrupted: the job stopped reporting",
            utcnow(),
        )
    seed = data.seed if data.seed is not None else int(parsed_protocol(experiment).order.seed)
    run = PowerRun(
        experiment_id=experiment_id,
        status="running",
        subjects=list(data.subjects),
        studies=data.studies,
        alpha=data.alpha,
        seed=seed,
        pse_shift=data.pse_shift,
        requested_by=actor,
    )
    db.add(run)
    db.flush()
    audit.record(
        db,
        actor=actor,
        action="power.start",
        entity="power_run",
        entity_id=run.id,
        after={"experiment_id": experiment_id, **data.model_dump(), "seed": seed},
    )
    return run


def request_cancel(db: Session, experiment_id: int, *, actor: str) -> PowerRun:
    """Ask the running analysis to stop (409 if none runs); the job stops at its next report."""
    run = latest_run(db, experiment_id)
    if run.status != "running" or _stale(run):
        raise Conflict(f"no power analysis of experiment {experiment_id} is running (the newest is {status_of(run)})")
    run.cancel_requested = True
    audit.record(db, actor=actor, action="power.cancel", entity="power_run", entity_id=run.id)
    return run


# ------------------------------------------------------------------------------ the job


def _report(database: Database, run_id: int, done: int) -> bool:
    """Store the progress; True if a cancel was asked for."""
    with database.unit_of_work(write=True) as db:
        run = repo.get(db, run_id)
        if run is None:  # the experiment was deleted meanwhile
            return True
        run.studies_done = done
        run.updated_at = utcnow()
        if run.first_progress_at is None and done > 0:
            run.first_progress_at, run.first_progress_done = run.updated_at, done
        return bool(run.cancel_requested)


def _finish(database: Database, run_id: int, *, status: str, result=None, error: str | None = None) -> None:
    with database.unit_of_work(write=True) as db:
        run = repo.get(db, run_id)
        if run is None:
            return
        run.status, run.result, run.error = status, result, error
        run.finished_at = run.updated_at = utcnow()
        if result is not None:
            run.studies_done = int(result["studies"])
        audit.record(
            db,
            actor="power-job",
            action=f"power.{status}",
            entity="power_run",
            entity_id=run.id,
            after={"studies_done": run.studies_done, "error": error},
        )


def run_job(
    database: Database,
    run_id: int,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    stopping: Callable[[], bool] = lambda: False,
) -> str:
    """The body of a power job: simulate, report progress, store the result; returns the status.

    ``workers == 0`` runs the studies in this process; otherwise on the Dask scheduler at
    ``scheduler`` or an embedded local cluster of ``workers`` processes. ``stopping()``
    (the server shutting down) cancels like a user's request.
    """
    with database.unit_of_work(write=False) as db:
        run = repo.get(db, run_id)
        if run is None:
            return "missing"
        protocol = parsed_protocol(get_experiment(db, run.experiment_id))
        sizes, studies, seed, alpha = list(run.subjects), run.studies, run.seed, run.alpha
        pse_shift = run.pse_shift
    state = {"last": 0.0, "cancel": False}

    def progress(done: int, total: int) -> None:
        now = time.monotonic()
        if now - state["last"] >= PROGRESS_EVERY_S or done == total:
            state["last"] = now
            state["cancel"] = _report(database, run_id, done)

    def cancelled() -> bool:
        return state["cancel"] or stopping()

    try:
        simulator = ProtocolSimulator(protocol, pse_shift=pse_shift)
        if workers == 0 and not scheduler:
            result = run_power(
                simulator, sizes=sizes, studies=studies, seed=seed, alpha=alpha, progress=progress, cancelled=cancelled
            )
        else:
            with dask_client(scheduler, workers=workers) as client:
                result = run_power(
                    simulator,
                    sizes=sizes,
                    studies=studies,
                    seed=seed,
                    alpha=alpha,
                    client=client,
                    progress=progress,
                    cancelled=cancelled,
                )
    except PowerCancelled:
        _finish(database, run_id, status="cancelled", error="cancelled" if not stopping() else "the server stopped")
        return "cancelled"
    except Exception as exc:  # the run must end with its reason, whatever broke
        log.exception("power run %s failed", run_id)
        _finish(database, run_id, status="failed", error=f"{type(exc).__name__}: {exc}")
        return "failed"
    _finish(database, run_id, status="complete", result=result.as_json())
    return "complete"
