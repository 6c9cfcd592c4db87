"""The idempotent demo seed: an experimenter login, the chapter's two experiments and an optimize one."""

from __future__ import annotations

from typing import TextIO

from app.accounts import service as accounts
from app.config import Settings
from app.db import Database
from app.dryruns.service import dry_run_session
from app.experiments import members
from app.experiments import service as experiments
from app.experiments.schemas import ExperimentCreate
from app.sessions import repository as session_repo
from app.sessions import service as sessions
from app.sessions.schemas import SessionCreate
from app.subjects import service as subject_service
from app.subjects.schemas import Consent, SubjectCreate

DEMO_EXP1 = "Rahman & Ikeura 2011 — Experiment 1 (dry run)"
DEMO_EXP2 = "Rahman & Ikeura 2011 — Experiment 2"
DEMO_OPT = "Each subject's best assist (optimize)"


def seed_demo(database: Database, settings: Settings, *, subjects: int = 6, out: TextIO) -> None:
    """Create what is missing; never touches what exists. Prints the experimenter login."""

    login_file = settings.data_dir / "demo-login.txt"
    with database.unit_of_work() as db:
        user, password = accounts.ensure_demo_user(db)
        username, user_id = user.username, user.id
    if password is not None:
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        login_file.write_text(f"{username}\n{password}\n")
        login_file.chmod(0o600)
    elif login_file.exists():
        password = login_file.read_text().splitlines()[1]

    session_ids: list[int] = []
    with database.unit_of_work() as db:
        exp1 = experiments.repo.get_by_name(db, DEMO_EXP1)
        if exp1 is None:
            exp1 = experiments.create_experiment(
                db,
                ExperimentCreate(
                    name=DEMO_EXP1,
                    preset="rahman2011-exp1",
                    seed=2011,
                    description="Virtual subjects from sim_backend's default cohort, run end to end.",
                ),
                actor="demo",
            )
        exp2 = experiments.repo.get_by_name(db, DEMO_EXP2)
        if exp2 is None:
            exp2 = experiments.create_experiment(
                db, ExperimentCreate(name=DEMO_EXP2, preset="rahman2011-exp2", seed=2012), actor="demo"
            )
        opt = experiments.repo.get_by_name(db, DEMO_OPT)
        if opt is None:  # no session: a dry run or a person's session starts from its page
            opt = experiments.create_experiment(
                db, ExperimentCreate(name=DEMO_OPT, preset="rahman2011-optimize", seed=2013), actor="demo"
            )
        for experiment in (exp1, exp2, opt):  # the demo login owns the demo experiments (docs/access.md)
            if members.role_of(db, experiment.id, user_id) is None:
                members.add(db, experiment.id, user_id, "owner", actor="demo")
        for i in range(1, subjects + 1):
            code = f"V{i:02d}"
            subject = subject_service.get_by_code(db, code)
            if subject is None:
                subject = subject_service.create_subject(
                    db,
                    SubjectCreate(
                        code=code, notes="virtual subject (sim_backend default cohort)", consent=Consent(by="demo")
                    ),
                    actor="demo",
                )
            session = session_repo.find_session(db, exp1.id, subject.id)
            if session is None:
                session = sessions.create_session(
                    db, exp1.id, SessionCreate(subject_id=subject.id, operator="virtual"), actor="demo"
                )
            if session.status not in ("complete", "abandoned"):
                session_ids.append(session.id)
    for n, session_id in enumerate(session_ids, 1):
        print(f"demo: dry run of session {session_id} ({n}/{len(session_ids)}) ...", file=out, flush=True)
        dry_run_session(database, session_id)
    print("", file=out)
    print(
        f"AssistLab demo ready. Experimenter login: {username} / {password or '(set on first run; see var/demo-login.txt)'}",
        file=out,
        flush=True,
    )
