"""Optimize trials: each trial's setting from its box size's stored search trials.

The search of a box size is a pure function of the protocol, the session seed and the
completed search trials (their points, answers and metrics), `app.protocols.optimize_run`;
nothing of it is kept but those and, on each trial, the stimulus it presented. A skipped
or superseded trial is not in the replay, so a re-run replaces its predecessor; a trial
the rig faulted is no observation either, but its setting is passed as ``faulted``, so
the re-run proposes elsewhere.
"""

from __future__ import annotations

import json
import threading
from collections import OrderedDict
from typing import Any

from sqlalchemy.orm import Session

from app.errors import Conflict
from app.protocols import OptimizeRun, OptimizeTrial, Protocol, confirm_stimulus, optimize_run
from app.responses import repository as repo
from app.responses.models import answer_dict
from app.sessions import repository as session_repo
from app.sessions.models import METRIC_COLUMNS, ExperimentSession, Trial

SEARCH = "optimize|size="
BEST = "optimize-best|size="
# Replays by their whole input (protocol, box, seed, trials): the runner page polls every
# second and a replay fits a model, so the same input is fitted once per process.
_RUNS: OrderedDict[str, OptimizeRun] = OrderedDict()
_RUNS_LOCK = threading.Lock()
_RUNS_KEPT = 32


def search_key(box: str) -> str:
    return f"{SEARCH}{box}"


def is_optimize(protocol: Protocol) -> bool:
    return protocol.optimize is not None


def trial_metrics(trial: Trial) -> dict[str, float]:
    """The trial's measured metrics as the objective takes them (missing ones left out)."""
    return {name: float(v) for name in METRIC_COLUMNS if (v := getattr(trial, name)) is not None}


def box_run(
    db: Session, protocol: Protocol, session: ExperimentSession, box: str, *, before_slot: int | None = None
) -> OptimizeRun:
    """The box size's search replayed from its completed search trials (before ``before_slot``)."""
    limit = len(session.schedule["slots"]) if before_slot is None else before_slot
    done = session_repo.completed_of_condition(db, session.id, search_key(box), before_slot=limit)
    answers = repo.responses_of_trials(db, [t.id for t in done])
    trials = [
        OptimizeTrial(
            point=dict((t.stimulus or {}).get("point") or {}),
            answers=[answer_dict(r) for r in answers[t.id]],
            metrics=trial_metrics(t),
        )
        for t in done
    ]
    # the rig's faults of this search, up to this slot (earlier attempts of a re-run slot too)
    faults = session_repo.faulted_of_condition(db, session.id, search_key(box), up_to_slot=limit)
    faulted = [dict(p) for t in faults if (p := (t.stimulus or {}).get("point"))]
    return replay(protocol, box, session.seed, trials, faulted)


def replay(
    protocol: Protocol,
    box: str,
    session_seed: int,
    trials: list[OptimizeTrial],
    faulted: list[dict[str, float]] | None = None,
) -> OptimizeRun:
    """`optimize_run`, remembered by its input (the same input always gives the same run)."""
    faulted = faulted or []
    key = json.dumps(
        [
            protocol.model_dump(mode="json"),
            box,
            session_seed,
            [[t.point, t.answers, t.metrics] for t in trials],
            faulted,
        ],
        sort_keys=True,
    )
    with _RUNS_LOCK:
        run = _RUNS.get(key)
        if run is not None:
            _RUNS.move_to_end(key)
            return run
    run = optimize_run(protocol, box, session_seed=session_seed, trials=trials, faulted=faulted)
    with _RUNS_LOCK:
        _RUNS[key] = run
        while len(_RUNS) > _RUNS_KEPT:
            _RUNS.popitem(last=False)
    return run


def stimulus_of(db: Session, protocol: Protocol, session: ExperimentSession, trial: Trial) -> dict[str, Any]:
    """What an optimize trial presents: the next proposal of a search slot, or one arm of
    the confirmation block (the recommendation, or the fixed mass condition)."""
    key, box = trial.condition_key, trial.condition["size"]
    if key.startswith(SEARCH):
        run = box_run(db, protocol, session, box, before_slot=trial.slot)
        if run.next is None:
            raise Conflict(f"trial {trial.id} cannot be run: the search of box size {box!r} has used its budget")
        return run.next.to_dict()
    run = box_run(db, protocol, session, box, before_slot=trial.slot)
    if run.recommended is None:
        raise Conflict(f"trial {trial.id} cannot be run: the search of box size {box!r} has no recommendation yet")
    arm = "recommended" if key.startswith(BEST) else "fixed"
    return confirm_stimulus(protocol, run, arm).to_dict()


def warm(db: Session, protocol: Protocol, session: ExperimentSession, trial: Trial) -> None:
    """Replay a pending optimize trial's search now (a read), so that `stimulus_of` in the
    write turn that starts the trial finds the run remembered and holds the turn briefly."""
    if protocol.optimize is None or trial.state != "pending":
        return
    try:
        stimulus_of(db, protocol, session, trial)
    except Conflict:
        pass  # begin_run says so, in its own transaction
