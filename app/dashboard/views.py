"""What the dashboard shows of sessions: read models built from the database alone.

Everything here is read from the database (and, for a dry run, the process's runner), so
the session runner page is the same after a reload, in another worker process, or after
a server restart.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sqlalchemy.orm import Session

from app.dashboard import optimize as optimize_view
from app.db import utcnow
from app.experiments import service as experiments
from app.protocols import MANEUVERABILITY_SCALE, PERFORMANCE_SCALE, Prompt, Protocol, next_prompt
from app.responses import service as answers
from app.responses.service import answer_dict
from app.sessions import live
from app.sessions import repository as repo
from app.sessions import service as sessions
from app.sessions.models import ExperimentSession, ForceCalibration, Trial
from app.subjects import service as subjects
from app.tablet import service as tablet_service
from app.web.formatting import kg, scale_value, weight

OPEN_STATUSES = ("scheduled", "running", "paused")
# A virtual session with no trial started or completed for this long is not being dry-run.
DRY_RUN_IDLE_S = 10.0


@dataclass
class SessionRow:
    id: int
    subject_id: int
    subject_code: str
    operator: str
    status: str
    slots_complete: int
    n_slots: int
    started_at: dt.datetime | None
    ended_at: dt.datetime | None
    pilot: bool = False

    @property
    def percent(self) -> int:
        return round(100 * self.slots_complete / self.n_slots) if self.n_slots else 0


def session_rows(db: Session, experiment_id: int) -> list[SessionRow]:
    """The experiment's sessions with their progress, in enrolment order (two queries, no trials)."""
    sessions = repo.list_sessions(db, experiment_id)
    counts = repo.complete_counts(db, [s.id for s in sessions])
    codes = {s.id: s.code for s in subjects.list_subjects(db)}
    return [
        SessionRow(
            s.id,
            s.subject_id,
            codes.get(s.subject_id, "?"),
            s.operator,
            s.status,
            counts.get(s.id, 0),
            len(s.schedule["slots"]),
            s.started_at,
            s.ended_at,
            s.pilot,
        )
        for s in sessions
    ]


@dataclass
class TabletStatus:
    paired: bool = False
    online: bool = False
    last_seen: dt.datetime | None = None


def tablet_status(db: Session, session_id: int) -> TabletStatus:
    """The paired tablet's status (`app.tablet.service.tablet_status`)."""
    status = tablet_service.tablet_status(db, session_id)
    return TabletStatus(paired=status["paired"], online=status["online"], last_seen=status["last_seen_at"])


_RATING_WORDS = {**{v: w for v, w in MANEUVERABILITY_SCALE}}
_PERFORMANCE_WORDS = {v: w for v, w in PERFORMANCE_SCALE}


@dataclass
class ResponseLine:
    what: str
    answer: str
    at: dt.datetime


def _response_lines(protocol: Protocol, responses: list[Any]) -> list[ResponseLine]:
    ins = protocol.instruments
    if ins.weight_estimation is not None:
        labels = ins.weight_estimation.labels()
    else:
        labels = ins.adaptive.comparison.labels() if ins.adaptive is not None else {}
    lines = []
    for r in responses:
        if r.kind == "maneuverability":
            value = int(r.value)
            lines.append(
                ResponseLine(
                    "Maneuverability", f"{scale_value(value)} {_RATING_WORDS.get(value, '')}".strip(), r.created_at
                )
            )
        elif r.kind == "performance":
            value = int(r.value)
            lines.append(
                ResponseLine(
                    f"Performance · {r.criterion.replace('_', ' ')}",
                    f"{scale_value(value)} {_PERFORMANCE_WORDS.get(value, '')}".strip(),
                    r.created_at,
                )
            )
        elif r.kind == "weight_judgement":
            label = labels.get(r.reference_kg, "?")
            lines.append(ResponseLine(f"Reference {label} ({weight(r.reference_kg)})", r.judgement, r.created_at))
        elif r.kind == "interval_judgement":
            lines.append(ResponseLine("Heavier lift", r.judgement, r.created_at))
        else:
            lines.append(ResponseLine("Weight estimate", weight(r.value), r.created_at))
    return lines


@dataclass
class RunnerView:
    """Everything the session runner page shows, at one instant."""

    session: ExperimentSession
    experiment_id: int
    experiment_name: str
    subject_code: str
    protocol: Protocol
    n_slots: int
    slots_complete: int
    eta_s: float | None
    trial: Trial | None
    responses: list[ResponseLine]
    prompt: Prompt | None
    attempts: list[Trial]
    tablet: TabletStatus
    dry_run_active: bool
    rig_live: bool = False
    # The latest completed trial, while it may still be re-run (nothing after it has run).
    rerunnable_complete: Trial | None = None
    # An optimize session's searches, one per box size (empty for any other protocol).
    optimize: list[optimize_view.OptimizeBox] = field(default_factory=list)
    # The session's latest force calibration (None: not calibrated) and the protocol's
    # limit on |gain − 1|.
    force_calibration: ForceCalibration | None = None
    force_gain_limit: float = 0.10
    now: dt.datetime = field(default_factory=utcnow)

    @property
    def force_gain_error(self) -> float | None:
        """|gain − 1| of the latest force calibration (None without one)."""
        c = self.force_calibration
        return None if c is None else abs(c.gain - 1.0)

    @property
    def force_gain_off(self) -> bool:
        """The latest force calibration's gain is off by more than the protocol allows."""
        error = self.force_gain_error
        return error is not None and error > self.force_gain_limit

    @property
    def percent(self) -> int:
        return round(100 * self.slots_complete / self.n_slots) if self.n_slots else 0

    @property
    def is_open(self) -> bool:
        return self.session.status in OPEN_STATUSES

    @property
    def can_run(self) -> bool:
        return (
            self.trial is not None and self.trial.state == "pending" and self.session.status in ("scheduled", "running")
        )

    @property
    def can_rerun(self) -> bool:
        return self.trial is not None and self.trial.state in ("faulted", "awaiting_responses") and self.is_open

    @property
    def polling(self) -> bool:
        """Poll while something can change without this page's own action."""
        return self.is_open

    @property
    def adaptive(self) -> bool:
        """An adaptive protocol: a condition's run may finish before its last slot."""
        return self.protocol.instruments.adaptive_method is not None

    @property
    def of_slots(self) -> str:
        """ "of N" after "Trial k": an adaptive session's N is an upper bound."""
        return f"of at most {self.n_slots}" if self.adaptive else f"of {self.n_slots}"

    @property
    def fidelity_checked(self) -> int:
        """Attempts in the record (not superseded) whose stimulus-fidelity check has run."""
        return sum(1 for t in self.attempts if t.fidelity is not None and not t.superseded)

    @property
    def fidelity_flagged(self) -> int:
        """Of `fidelity_checked`, those the check flagged."""
        return sum(1 for t in self.attempts if fidelity_flagged(t) and not t.superseded)

    @property
    def rerun_reason(self) -> str:
        """The reason the re-run form of the latest completed trial starts with: the
        fidelity check's, when it flagged that trial."""
        done = self.rerunnable_complete
        if done is None or not fidelity_flagged(done):
            return ""
        return "stimulus fidelity: " + "; ".join(done.fidelity["reasons"] or ["flagged"])  # type: ignore[index]

    @property
    def slots_skipped(self) -> int:
        return sum(1 for t in self.attempts if t.state == "skipped")

    @property
    def stimulus_text(self) -> str:
        """What the rig or the experimenter presents in an adaptive trial (the subject never sees it)."""
        if self.trial is None or not self.adaptive:
            return ""
        comparison = self.protocol.instruments.adaptive.comparison  # type: ignore[union-attr]
        per = self.protocol.slots_per_condition
        s = self.trial.stimulus
        if s is None:
            if comparison.kind == "rendered":
                return (
                    "The rig renders two lifts: the standard and a comparison; its level is chosen when the trial runs."
                )
            return "The reference weight to hand over is chosen when the trial runs."
        where = f"{s['method'].replace('_', ' ')} · track {s['track']} · trial {s['index'] + 1} of at most {per} of this condition"
        if s["comparison"] == "rendered":
            order = "comparison, then standard" if s["interval"] == 1 else "standard, then comparison"
            return f"The rig renders two lifts ({order}); comparison m2 = {s['level_kg']:.4g} kg. {where}"
        return f"After the run, hand over reference {s['reference_label']} ({s['level_kg']:.4g} kg). {where}"

    def attempt_condition(self, trial: Trial) -> str:
        """The Attempts table's condition: an optimize trial's phase and setting once it has run."""
        if self.protocol.optimize is None or not trial.stimulus:
            return trial.condition_key
        return optimize_view.attempt_text(trial)

    @property
    def condition_text(self) -> str:
        if self.trial is None:
            return ""
        if self.protocol.optimize is not None:
            return optimize_view.trial_setting_text(self.protocol, self.trial)
        c = self.trial.condition
        if c["mass_law"] == "exponential":
            m = c["mass"]
            mass = (
                f"law {c['mass_name']}: m1 = {kg(m['amplitude'])}·e^(−{m['rate']:g}t) + {weight(m['final'])}, "
                f"m2 = {weight(c['m2_kg'])}"
            )
        else:
            mass = f"m1 = {weight(c['m1_kg'])}, m2 = {weight(c['m2_kg'])}"
        return f"{mass} · {c['size']} box"


def fidelity_flagged(trial: Trial) -> bool:
    """Whether the trial's stimulus-fidelity check flagged it."""
    return bool(trial.fidelity and trial.fidelity.get("flagged"))


def _eta(db: Session, session: ExperimentSession, remaining: int, duration_s: float) -> float | None:
    """Remaining slots × the mean time per slot so far (from completion times)."""
    if remaining <= 0:
        return 0.0
    times = repo.completion_times(db, session.id)
    if len(times) >= 2:
        per_slot = (times[-1] - times[0]).total_seconds() / (len(times) - 1)
    elif times and session.started_at is not None:
        per_slot = (times[0] - session.started_at).total_seconds()
    else:
        return None
    return remaining * max(per_slot, duration_s)


def runner_view(
    db: Session, session_id: int, *, dry_run_active: bool = False, data_dir: Path | None = None
) -> RunnerView:
    """The runner page's view; ``data_dir`` holds the live traces that say the rig is live."""

    session = sessions.get_session(db, session_id)
    experiment = experiments.get_experiment(db, session.experiment_id)
    protocol = experiments.parsed_protocol(experiment)
    attempts = repo.attempts_of(db, session.id)
    n_slots = len(session.schedule["slots"])
    done = sum(1 for t in attempts if t.state == "complete" and not t.superseded)
    skipped = sum(1 for t in attempts if t.state == "skipped")
    trial = sessions.current_trial(db, session)
    if session.operator == "virtual" and session.status == "running" and not dry_run_active:
        # Another worker process may be dry-running it: recent activity says so.
        stamps = [s for t in attempts for s in (t.started_at, t.completed_at) if s is not None]
        dry_run_active = bool(stamps) and (utcnow() - max(stamps)).total_seconds() < DRY_RUN_IDLE_S
    responses, prompt = [], None
    if trial is not None:
        stored = answers.open_responses(db, trial.id)
        responses = _response_lines(protocol, stored)
        if trial.state == "awaiting_responses":
            prompt = next_prompt(
                protocol, [answer_dict(r) for r in stored], trial_seed=trial.trial_seed, stimulus=trial.stimulus
            )
    return RunnerView(
        session=session,
        experiment_id=experiment.id,
        experiment_name=experiment.name,
        subject_code=subjects.get_subject(db, session.subject_id).code,
        protocol=protocol,
        n_slots=n_slots,
        slots_complete=done,
        # An adaptive session's remaining slots are an upper bound (its runs may stop earlier).
        eta_s=_eta(db, session, n_slots - done - skipped, protocol.trial_duration_s),
        trial=trial,
        responses=responses,
        prompt=prompt,
        attempts=attempts,
        tablet=tablet_status(db, session.id),
        dry_run_active=dry_run_active,
        rig_live=trial is not None and trial.state == "running" and live.is_live(data_dir, trial.id),
        rerunnable_complete=sessions.rerunnable_complete(db, session),
        optimize=optimize_view.optimize_boxes(db, protocol, session, attempts, trial) if protocol.optimize else [],
        force_calibration=next(reversed(repo.force_calibrations(db, session.id)), None),
        force_gain_limit=protocol.fidelity.force_gain_rel,
    )
