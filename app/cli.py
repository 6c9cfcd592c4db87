"""The `assistlab` command: serve, migrate, demo, dry-run, accounts, members, audit, backup, simulate, analyze, report, export, import, power."""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from app.config import InsecureSettings, get_settings


def _database():
    from app.db import Database
    from app.storage import ensure_private_database

    ensure_private_database(get_settings().database_url)  # a new SQLite file is created 0600
    settings = get_settings()
    return Database(settings.database_url, busy_timeout_s=settings.busy_timeout_s)


def cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    settings = get_settings()
    settings.resolved_secret_key()  # refuse a bad key here, before workers start
    trusted = ",".join(p.strip() for p in settings.trusted_proxies.split(",") if p.strip())
    uvicorn.run(
        "app.main:create_served_app",
        factory=True,
        host=args.host,
        port=args.port,
        workers=args.workers,
        # X-Forwarded-For/-Proto are believed from ASSISTLAB_TRUSTED_PROXIES only (uvicorn's
        # own default trusts 127.0.0.1, so any local client could pick its address and so
        # slip past the per-address login and pairing limits).
        proxy_headers=bool(trusted),
        forwarded_allow_ips=trusted or None,
        log_level=args.log_level,
    )
    return 0


def cmd_migrate(args: argparse.Namespace) -> int:
    from app.migrate import upgrade

    upgrade(get_settings().database_url, args.revision)
    print(f"database at revision {args.revision}: {_redacted(get_settings().database_url)}")
    return 0


def _redacted(url: str) -> str:
    from sqlalchemy.engine import make_url

    return make_url(url).render_as_string(hide_password=True)


def cmd_demo(args: argparse.Namespace) -> int:
    from app.demo import seed_demo

    seed_demo(_database(), get_settings(), subjects=args.subjects, out=sys.stdout)
    return 0


def cmd_create_user(args: argparse.Namespace) -> int:
    from app.accounts import service

    if not args.password_stdin:
        print("error: --password-stdin is required (the password is read from standard input)", file=sys.stderr)
        return 2
    password = sys.stdin.readline().rstrip("\r\n")
    with _database().unit_of_work() as db:
        user = service.create_user(db, args.name, password, args.role, actor="cli")
        print(f"created {user.role} {user.username}")
    return 0


def cmd_create_token(args: argparse.Namespace) -> int:
    import datetime as dt

    from app.accounts import service

    expires_at = None
    if args.expires_days is not None:
        expires_at = dt.datetime.now(dt.UTC) + dt.timedelta(days=args.expires_days)
    with _database().unit_of_work() as db:
        _token, plaintext = service.create_api_token(
            db, args.name, name=args.label, actor="cli", scope=args.scope, expires_at=expires_at
        )
    print(plaintext)
    return 0


def cmd_reset_password(args: argparse.Namespace) -> int:
    from app.accounts import service

    if not args.password_stdin:
        print("error: --password-stdin is required (the password is read from standard input)", file=sys.stderr)
        return 2
    password = sys.stdin.readline().rstrip("\r\n")
    with _database().unit_of_work() as db:
        user = service.reset_password_by_name(db, args.name, password, actor="cli")
        print(f"password of {user.username} reset; its login sessions ended")
    return 0


def cmd_deactivate_user(args: argparse.Namespace) -> int:
    from app.accounts import service

    with _database().unit_of_work() as db:
        user = service.deactivate_by_name(db, args.name, actor="cli")
        print(f"{user.username} deactivated; its login sessions ended and its tokens revoked")
    return 0


def cmd_member(args: argparse.Namespace) -> int:
    from app.experiments import members

    with _database().unit_of_work() as db:
        experiment = _experiment(db, args.experiment)
        member = members.add_by_username(db, experiment.id, args.user, args.role, actor="cli")
        print(f"{member.username} is {member.role} of {experiment.name!r}")
    return 0


def _seal_all(database) -> None:
    """Seal every pending event (PostgreSQL: waits its turn if a server's sealer is sealing)."""
    from app.audit.service import has_pending, seal_pending

    deadline = time.monotonic() + 30
    while True:
        with database.unit_of_work(write=True) as db:
            seal_pending(db)
        with database.unit_of_work(write=False) as db:
            if not has_pending(db) or time.monotonic() > deadline:
                return
        time.sleep(0.1)


def cmd_audit_verify(args: argparse.Namespace) -> int:
    from app.audit.service import BadCheckpoint, chain_key, parse_checkpoint, verify

    against = None
    if args.against is not None:
        text = Path(args.against).read_text() if Path(args.against).is_file() else args.against
        try:
            against = parse_checkpoint(text, chain_key())
        except BadCheckpoint as exc:
            print(f"--against: {exc}", file=sys.stderr)
            return 2
    with _database().unit_of_work(write=False) as db:
        report = verify(db, against=against)
    if report.ok:
        pending = f" ({report.pending} written, not yet sealed)" if report.pending else ""
        since = f"; the checkpoint's head (event {against.seq}) is intact" if against is not None else ""
        print(f"audit chain ok: {report.checked} events verified{pending}{since}")
        return 0
    where = f"event {report.broken_seq}" if report.broken_seq is not None else "an unsealed event"
    print(
        f"audit chain BROKEN at {where}: {report.reason} ({report.checked} events before it verified)",
        file=sys.stderr,
    )
    return 1


def cmd_audit_checkpoint(args: argparse.Namespace) -> int:
    from app.audit.service import chain_key, checkpoint

    database = _database()
    _seal_all(database)
    with database.unit_of_work(write=False) as db:
        head = checkpoint(db)
    print(head.token(chain_key()))
    print(
        f"checkpoint of event {head.seq}: keep this line outside the server; "
        "`assistlab audit verify --against LINE` finds events removed or rewritten since",
        file=sys.stderr,
    )
    return 0


def cmd_backup(args: argparse.Namespace) -> int:
    from app.backup import backup

    path = backup(get_settings().database_url, args.path)
    print(f"backup written to {path}")
    return 0


def cmd_restore(args: argparse.Namespace) -> int:
    from app.backup import restore

    safety = restore(get_settings().database_url, args.path)
    if safety is not None:
        print(f"the database as it was is kept in {safety}")
    print(f"database restored from {args.path} (integrity, schema revision and audit chain checked first)")
    return 0


def cmd_simulate(args: argparse.Namespace, rest: list[str]) -> int:
    from sim_backend.cli import main as simulate_main

    return simulate_main(rest)


def _experiment(db, ref: str):
    from app.exports.records import resolve_experiment

    return resolve_experiment(db, ref)


def cmd_analyze(args: argparse.Namespace) -> int:
    import json

    from app.reports.service import analyze

    with _database().unit_of_work(write=False) as db:
        experiment = _experiment(db, args.experiment)
        other = _experiment(db, args.compare) if args.compare else None
        result = analyze(
            db,
            experiment,
            compare_with=other,
            include_pilots=args.include_pilots,
            exclude_flagged=args.exclude_flagged,
        ).as_json()
    if args.json:
        json.dump(result, sys.stdout, indent=2, ensure_ascii=False)
        sys.stdout.write("\n")
        return 0
    print(
        f"{result['experiment']['name']}: {result['n_subjects']} subjects, "
        f"{result['experiment']['attempts']['analysed']} trials analysed"
    )
    for a in result["anovas"]:
        print(f"{a['name']}: " + (a["error"] or "; ".join(f"{k}: {v}" for k, v in a["apa"].items())))
    optimization = result["optimization"]
    if optimization is not None:
        from app.analysis import format_paired

        for s in optimization["searches"]:
            rec = s["recommended"]
            best = (
                "no recommendation yet" if rec is None else ", ".join(f"{k} = {v:.3g}" for k, v in rec["point"].items())
            )
            print(f"{s['subject']}, {s['box']}: {s['n_search']} search trials, recommended {best}")
        for c in optimization["confirmation"]:
            t = c["objective"]["test"]
            print(f"confirmation, {c['box']}: objective recommended − {c['compare_with']}: {format_paired(t)}")
    return 0


def _figure(value, digits: int) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def cmd_calibrate_force(args: argparse.Namespace) -> int:
    import json

    from app.sessions import calibration
    from app.sessions.rig import RigConfig
    from app.sessions.schemas import ForceCalibrationPublic

    database = _database()
    config = RigConfig.from_settings(get_settings())
    with database.unit_of_work(write=False) as db:
        experiment = _experiment(db, args.experiment)
        session_id = calibration.session_of(db, experiment.id, args.subject)
        setup = calibration.prepare(db, session_id, config)
        limit = calibration.force_gain_limit(db, experiment.id)
    print(
        f"reading the force sensor with {args.reference_mass_kg:g} kg on the handle; "
        "lift the weight off when asked ...",
        file=sys.stderr,
    )
    result = calibration.measure(setup, args.reference_mass_kg)  # the rig works outside any transaction
    with database.unit_of_work(write=True) as db:
        stored = ForceCalibrationPublic.model_validate(calibration.record(db, setup, result, actor="cli"))
    if args.json:
        json.dump(stored.model_dump(mode="json"), sys.stdout, indent=2)
        print()
        return 0
    error = abs(stored.gain - 1.0)
    verdict = "ok" if error <= limit else f"off by {error * 100:.0f} % (limit {limit * 100:g} %): trials flagged"
    print(f"{experiment.name}, {args.subject}: force gain {stored.gain:.3f} ({stored.rig_mode} rig): {verdict}")
    return 0


def cmd_fidelity(args: argparse.Namespace) -> int:
    import json

    from app.sessions import fidelity

    database = _database()
    with database.unit_of_work(write=False) as db:
        experiment = _experiment(db, args.experiment)
        experiment_id, name = experiment.id, experiment.name
    # Trials stored without a record (before the check existed, imported ones have no
    # samples) are checked first; --recompute checks every stored trial again.
    done = fidelity.recompute_fidelity(database, experiment_id, actor="cli", everything=args.recompute)
    if done.checked or done.without_samples:
        print(
            f"{name}: {done.checked} trial(s) checked and stored, {done.flagged} flagged"
            + (f", {done.without_samples} without samples" if done.without_samples else ""),
            file=sys.stderr,
        )
    with database.unit_of_work(write=False) as db:
        rows = fidelity.experiment_fidelity(db, experiment_id)
    by_subject = fidelity.fidelity_counts(rows, lambda r: r.subject_code)
    by_condition = fidelity.fidelity_counts(rows, lambda r: r.condition_key)
    if args.json:
        body = {
            "experiment": {"id": experiment_id, "name": name},
            "trials": [
                {
                    "trial_id": r.trial_id,
                    "subject": r.subject_code,
                    "session_id": r.session_id,
                    "trial": r.slot + 1,
                    "attempt": r.attempt,
                    "state": r.state,
                    "superseded": r.superseded,
                    "condition_key": r.condition_key,
                    "fidelity": r.fidelity,
                }
                for r in rows
            ],
            "sessions": {k: vars(c) for k, c in by_subject.items()},
            "conditions": {k: vars(c) for k, c in by_condition.items()},
        }
        json.dump(body, sys.stdout, indent=2, ensure_ascii=False)
        sys.stdout.write("\n")
        return 0
    print(
        "subject\ttrial\tattempt\tstate\tcondition\tm1_kg\tapparent_m1_kg\tfriction_n\tlatency_ms\ttracking_rms\tlate\tcheck"
    )
    for r in rows:
        f = r.fidelity or {}
        check = "–" if r.fidelity is None else ("flagged: " + "; ".join(f.get("reasons") or ()) if r.flagged else "ok")
        print(
            "\t".join(
                [
                    r.subject_code,
                    str(r.slot + 1),
                    str(r.attempt),
                    r.state + (" (superseded)" if r.superseded and r.state != "superseded" else ""),
                    r.condition_key,
                    _figure(f.get("commanded_m1_kg"), 3),
                    _figure(f.get("apparent_m1_kg"), 3),
                    _figure(f.get("apparent_friction_n"), 2),
                    _figure(f.get("latency_ms"), 1),
                    _figure(f.get("tracking_rms"), 4),
                    "–" if f.get("late_samples") is None else str(f["late_samples"]),
                    check,
                ]
            )
        )
    for title, counts in (("session", by_subject), ("condition", by_condition)):
        print(f"\nflagged per {title}:")
        for key, c in counts.items():
            unchecked = f", {c.unchecked} not checked" if c.unchecked else ""
            print(f"  {key}: {c.flagged} of {c.checked} checked{unchecked}")
    return 0


def cmd_dry_run(args: argparse.Namespace) -> int:
    import app.models  # noqa: F401  (every table, for the subjects' foreign keys)
    from app.dryruns.schemas import MAX_DRY_RUN_SUBJECTS
    from app.dryruns.service import create_dry_runs, dry_run_progress, dry_run_session

    if not 1 <= args.subjects <= MAX_DRY_RUN_SUBJECTS:
        print(f"error: --subjects must be from 1 to {MAX_DRY_RUN_SUBJECTS}", file=sys.stderr)
        return 2
    database = _database()
    with database.unit_of_work() as db:
        experiment = _experiment(db, args.experiment)
        experiment_id, name = experiment.id, experiment.name
        ids = [s.id for s in create_dry_runs(db, experiment_id, args.subjects, actor="cli")]
    for n, session_id in enumerate(ids, 1):
        dry_run_session(database, session_id)
        with database.unit_of_work(write=False) as db:
            row = dry_run_progress(db, experiment_id, [session_id]).sessions[0]
        print(f"{n}/{len(ids)} {row.subject_code}: session {session_id} {row.status}, {row.slots_complete} trials")
    print(f"dry run of {name!r} done; `assistlab analyze {experiment_id}` for the analysis")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from pathlib import Path

    from app.reports.render import parse_trial_ids, render_report

    with _database().unit_of_work(write=False) as db:
        experiment = _experiment(db, args.experiment)
        other = _experiment(db, args.compare) if args.compare else None
        html = render_report(
            db,
            experiment,
            trial_ids=parse_trial_ids(args.trials),
            compare_with=other,
            include_pilots=args.include_pilots,
            exclude_flagged=args.exclude_flagged,
        )
    Path(args.out).write_text(html, encoding="utf-8")
    print(f"report of {experiment.name!r} written to {args.out}", file=sys.stderr)
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from app.exports import formats
    from app.exports.progress import Progress

    database = _database()
    with database.unit_of_work(write=False) as db:
        experiment_id = _experiment(db, args.experiment).id
    chunks = formats.stream(
        database,
        experiment_id,
        args.format,
        include_notes=args.include_notes,
        progress=Progress(f"export {args.format}"),
    )
    if args.out == "-":
        for chunk in chunks:
            sys.stdout.buffer.write(chunk)
        sys.stdout.buffer.flush()
        return 0
    with open(args.out, "wb") as out:
        for chunk in chunks:
            out.write(chunk)
    print(f"{args.format} export written to {args.out}", file=sys.stderr)
    return 0


def cmd_import(args: argparse.Namespace) -> int:
    from app.exports.importer import ImportRejected, import_long
    from app.exports.progress import Progress

    try:
        database = _database()
        # The file is read twice: every row checked on its own, then each subject's rows
        # checked against the protocol and staged in short write transactions (live
        # sessions write in between); one short transaction publishes it all.
        result = import_long(
            database,
            args.experiment,
            lambda: _closing_lines(open(args.file, encoding="utf-8-sig", newline="")),
            create=args.create,
            actor="cli",
            source=args.file,
            progress=Progress("import"),
        )
    except ImportRejected as exc:
        for p in exc.problems:
            print(f"error: {args.file}: {p}", file=sys.stderr)
        print("error: nothing was imported", file=sys.stderr)
        return 1
    except UnicodeDecodeError as exc:
        print(
            f"error: {args.file}: not UTF-8 text (byte {exc.start} cannot be decoded); nothing was imported",
            file=sys.stderr,
        )
        return 1
    except FileNotFoundError:
        print(f"error: {args.file}: no such file", file=sys.stderr)
        return 1
    print(
        f"imported into {result.experiment_name!r} (id {result.experiment_id}"
        f"{', created' if result.created_experiment else ''}): {result.sessions} sessions, {result.trials} trials, "
        f"{result.responses} responses, {result.metrics} metrics; "
        f"{len(result.subjects_created)} subjects created; {result.derived_skipped} derived rows recomputed"
    )
    return 0


def _closing_lines(f):
    """The lines of an open text file, closed when they are read (or the reader is dropped)."""
    with f:
        yield from f


class _CliError(Exception):
    """A bad argument: exit 2 with ``error: <option> <rule>``."""


def _power_request(args: argparse.Namespace):
    from pydantic import ValidationError

    from app.power.schemas import PowerCreate
    from app.validation import describe_errors

    try:
        sizes = [int(part) for part in args.subjects.split(",") if part.strip()]
    except ValueError:
        raise _CliError(f"--subjects must be whole numbers separated by commas (got {args.subjects!r})") from None
    try:
        return PowerCreate(subjects=sizes, studies=args.studies, alpha=args.alpha, seed=args.seed)
    except ValidationError as exc:
        messages = [f"--{e['msg']}" for e in describe_errors(list(exc.errors()))]
        raise _CliError("; ".join(messages)) from None


def _power_protocol(ref: str):
    """The protocol of an experiment (id or name) or, if none has that name, of a preset."""
    from sqlalchemy.exc import OperationalError

    from app.errors import NotFound
    from app.experiments.service import parsed_protocol
    from app.protocols import PRESETS, get_preset

    try:
        with _database().unit_of_work(write=False) as db:
            experiment = _experiment(db, ref)
            return experiment.name, parsed_protocol(experiment)
    except (NotFound, OperationalError) as exc:
        if ref in PRESETS:
            return f"preset {ref}", get_preset(ref)
        if isinstance(exc, NotFound):
            raise NotFound(
                f"experiment {ref!r} not found (give its id, its exact name or a preset: {', '.join(PRESETS)})"
            ) from None
        raise


def cmd_optimize_check(args: argparse.Namespace) -> int:
    import json

    from app.optimization import run_check
    from app.protocols import get_preset

    if not 1 <= args.subjects <= 1000 or not 4 <= args.budget <= 100 or args.seed < 0:
        print("error: --subjects must be 1..1000, --budget 4..100, --seed >= 0", file=sys.stderr)
        return 2
    try:
        protocol = get_preset(args.preset)
    except KeyError:
        print(f"error: no preset {args.preset!r}", file=sys.stderr)
        return 2
    if protocol.optimize is None or (args.box and args.box not in {b.name for b in protocol.box_sizes}):
        print("error: the preset must have an optimize section and the box size", file=sys.stderr)
        return 2
    result = run_check(protocol, subjects=args.subjects, budget=args.budget, seed=args.seed, box=args.box)
    if args.json:
        json.dump(result.to_dict(), sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0

    def fmt(point: dict[str, float]) -> str:
        return ", ".join(f"{k}={v:.3g}" for k, v in point.items())

    print(
        f"optimize-check: {len(result.subjects)} subjects, budget {result.budget}, box {result.box}, seed {args.seed}"
    )
    print("subject  recommended              optimum                  regret  random  grid")
    for s in result.subjects:
        print(
            f"{s.subject:>7}  {fmt(s.recommended):<23}  {fmt(s.optimum):<23}  "
            f"{s.regret:6.3f}  {s.random_regret:6.3f}  {s.grid_regret:5.3f}"
        )
    m = result.mean_regret
    print(
        f"mean regret: optimizer {m['optimizer']:.3f}, random {m['random']:.3f}, grid {m['grid']:.3f}; "
        f"within 10 %: {result.within_10pct:.0%} of subjects; target {'met' if result.target_met else 'NOT met'}"
    )
    return 0


def cmd_power(args: argparse.Namespace) -> int:
    import json

    from app.exports.progress import Progress
    from app.power.cluster import dask_client, run_power
    from app.power.engine import ProtocolSimulator

    try:
        request = _power_request(args)
        if args.workers is not None and args.workers < 0:
            raise _CliError("--workers must be >= 0 (0: in this process)")
        if not -1 < args.pse_shift <= 10:
            raise _CliError(f"--pse-shift must be a relative change above -1 and at most 10 (got {args.pse_shift})")
    except _CliError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    name, protocol = _power_protocol(args.experiment)
    seed = request.seed if request.seed is not None else int(protocol.order.seed)
    scheduler = args.scheduler or get_settings().dask_scheduler
    simulator = ProtocolSimulator(protocol, pse_shift=args.pse_shift)
    bar = Progress(f"power: {name}")
    started = [False]

    def progress(done: int, total: int) -> None:
        if not started[0]:
            bar.start(total)
            started[0] = True
        bar.advance(done - bar.done)

    kwargs = dict(sizes=request.subjects, studies=request.studies, seed=seed, alpha=request.alpha, progress=progress)
    if args.workers == 0 and not scheduler:
        result = run_power(simulator, **kwargs)
    else:
        try:
            with dask_client(scheduler, workers=args.workers) as client:
                result = run_power(simulator, client=client, **kwargs)
        except OSError as exc:  # no scheduler at that address (distributed raises OSError on a timeout)
            print(f"error: --scheduler: cannot reach the Dask scheduler at {scheduler}: {exc}", file=sys.stderr)
            return 1
    bar.finish()
    out = result.as_json()
    if args.json:
        json.dump(out, sys.stdout, indent=2, ensure_ascii=False)
        sys.stdout.write("\n")
        return 0
    print(f"{name}: power at alpha {out['alpha']} over {out['studies']} simulated studies per N (seed {out['seed']})")
    print("power [95 % Monte Carlo interval], w = expected width of the test's interval")
    for test in out["tests"]:
        print(test["name"])
        cells = []
        for b in test["by_n"]:
            width = "—" if b["expected_ci_width"] is None else f"{b['expected_ci_width']:.3g}"
            cells.append(f"N={b['n']}: {b['power']:.2f} [{b['ci'][0]:.2f}, {b['ci'][1]:.2f}] w {width}")
        print("    " + "   ".join(cells))
    for note in out["notes"]:
        print(f"note: {note}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="assistlab", description="AssistLab experiment server and tools")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("serve", help="serve the web app and the JSON API")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--log-level", default="info")
    p.set_defaults(func=cmd_serve)

    p = sub.add_parser("migrate", help="apply the database migrations")
    p.add_argument("--revision", default="head")
    p.set_defaults(func=cmd_migrate)

    p = sub.add_parser("demo", help="seed the demo experiments (idempotent)")
    p.add_argument("--subjects", type=int, default=6, help="virtual subjects in the dry-run experiment")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("dry-run", help="virtual subjects run an experiment's whole protocol (a session each)")
    p.add_argument("experiment", help="id or name")
    p.add_argument("--subjects", type=int, default=1, help="virtual subjects (1 to 50)")
    p.set_defaults(func=cmd_dry_run)

    p = sub.add_parser("create-user", help="create an account")
    p.add_argument("name")
    p.add_argument("--role", choices=("admin", "experimenter"), default="experimenter")
    p.add_argument("--password-stdin", action="store_true", help="read the password from standard input")
    p.set_defaults(func=cmd_create_user)

    p = sub.add_parser("create-token", help="create a personal API token for a user (printed once)")
    p.add_argument("name", help="the user's name")
    p.add_argument("--label", default="cli", help="what the token is for")
    p.add_argument("--scope", choices=("write", "read"), default="write", help="read: GET and HEAD only")
    p.add_argument("--expires-days", type=int, help="the token ends by itself after this many days")
    p.set_defaults(func=cmd_create_token)

    p = sub.add_parser("reset-password", help="set a user's password (read from standard input); ends their sessions")
    p.add_argument("name")
    p.add_argument("--password-stdin", action="store_true", help="read the password from standard input")
    p.set_defaults(func=cmd_reset_password)

    p = sub.add_parser("deactivate-user", help="deactivate an account: its sessions end, its tokens are revoked")
    p.add_argument("name")
    p.set_defaults(func=cmd_deactivate_user)

    p = sub.add_parser("member", help="give a user a role on an experiment (e.g. an owner for an imported one)")
    p.add_argument("experiment", help="id or name")
    p.add_argument("user")
    p.add_argument("--role", choices=("viewer", "experimenter", "owner"), default="owner")
    p.set_defaults(func=cmd_member)

    p = sub.add_parser("audit", help="audit log tools")
    audit_sub = p.add_subparsers(dest="audit_command", required=True)
    v = audit_sub.add_parser("verify", help="verify the keyed chain; report the first broken link")
    v.add_argument(
        "--against", metavar="CHECKPOINT", help="a line printed by `audit checkpoint` (or a file holding it)"
    )
    v.set_defaults(func=cmd_audit_verify)
    c = audit_sub.add_parser("checkpoint", help="print the chain's signed head, for `verify --against`")
    c.set_defaults(func=cmd_audit_checkpoint)

    p = sub.add_parser("backup", help="write a consistent copy of the database while it is in use")
    p.add_argument("path", type=Path)
    p.set_defaults(func=cmd_backup)

    p = sub.add_parser(
        "restore", help="replace the database with a checked backup, keeping a safety copy (stop the server first)"
    )
    p.add_argument("path", type=Path)
    p.set_defaults(func=cmd_restore)

    sub.add_parser("simulate", help="simulate one trial (see `assistlab simulate --help`)", add_help=False)

    p = sub.add_parser("analyze", help="the chapter's summaries and ANOVAs of an experiment")
    p.add_argument("experiment", help="id or name")
    p.add_argument("--json", action="store_true", help="print every summary and ANOVA as JSON")
    p.add_argument("--compare", help="another experiment (id or name): Tables 6-7, Experiment 1 → 2")
    p.add_argument("--include-pilots", action="store_true", help="analyse the pilot sessions too")
    p.add_argument(
        "--exclude-flagged", action="store_true", help="leave out the trials the stimulus-fidelity check flagged"
    )
    p.set_defaults(func=cmd_analyze)

    p = sub.add_parser("report", help="write the self-contained HTML report")
    p.add_argument("experiment", help="id or name")
    p.add_argument("--out", required=True, help="the HTML file to write")
    p.add_argument("--trials", help="trial ids for the trajectories, e.g. 1,2 (default: first of each box)")
    p.add_argument("--compare", help="another experiment (id or name): Tables 6-7")
    p.add_argument("--include-pilots", action="store_true", help="analyse the pilot sessions too")
    p.add_argument(
        "--exclude-flagged", action="store_true", help="leave out the trials the stimulus-fidelity check flagged"
    )
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("fidelity", help="each trial's stimulus-fidelity figures, flagged trials per session/condition")
    p.add_argument("experiment", help="id or name")
    p.add_argument(
        "--recompute",
        action="store_true",
        help="check every stored trial again (default: only those without a record); stored and audited",
    )
    p.add_argument("--json", action="store_true", help="print the records and counts as JSON")
    p.set_defaults(func=cmd_fidelity)

    p = sub.add_parser(
        "calibrate-force",
        help="a session's force calibration with a reference weight on the handle (stored, audited; docs/rig.md)",
    )
    p.add_argument("experiment", help="id or name")
    p.add_argument("subject", help="the session's subject code")
    p.add_argument("--reference-mass-kg", type=float, required=True, help="mass of the reference weight, kg")
    p.add_argument("--json", action="store_true", help="print the stored calibration as JSON")
    p.set_defaults(func=cmd_calibrate_force)

    p = sub.add_parser("export", help="export an experiment's data (streamed)")
    p.add_argument("experiment", help="id or name")
    p.add_argument("--format", required=True, choices=("long", "wide", "json", "signals", "bids"))
    p.add_argument("--out", required=True, help="the file to write, - for standard output")
    p.add_argument("--include-notes", action="store_true", help="json: include the subjects' notes")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("import", help="import a long-format CSV (all rows or none)")
    p.add_argument("experiment", help="id or name (the name of the experiment to create with --create)")
    p.add_argument("file", help="the CSV file")
    p.add_argument("--create", action="store_true", help="create the experiment and its subjects where missing")
    p.set_defaults(func=cmd_import)

    p = sub.add_parser("power", help="power of an experiment's analysis by simulated studies (Dask)")
    p.add_argument("experiment", help="id or name (or a preset's name)")
    p.add_argument("--subjects", default="6,10,20,30", help="sample sizes, comma-separated (default 6,10,20,30)")
    p.add_argument("--studies", type=int, default=1000, help="simulated studies per sample size (default 1000)")
    p.add_argument("--alpha", type=float, default=0.05, help="significance level (default 0.05)")
    p.add_argument("--seed", type=int, help="seed of the studies (default: the experiment seed)")
    p.add_argument(
        "--pse-shift",
        type=float,
        default=0.0,
        help="adaptive protocols: an assumed relative change of the PSE and JND per mass set, "
        "e.g. 0.05 (default 0: the cohort's model)",
    )
    p.add_argument(
        "--scheduler",
        help="a Dask scheduler, tcp://host:8786 (default: ASSISTLAB_DASK_SCHEDULER, else a local cluster)",
    )
    p.add_argument(
        "--workers", type=int, help="processes of the local cluster (default: one per core; 0: this process)"
    )
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=cmd_power)

    p = sub.add_parser(
        "optimize-check", help="score the assist optimizer on virtual subjects against random search and the grid"
    )
    p.add_argument("--subjects", type=int, default=20, help="virtual subjects (default 20)")
    p.add_argument("--budget", type=int, default=20, help="search trials per subject (default 20)")
    p.add_argument("--seed", type=int, default=0, help="seed of the subjects and searches (default 0)")
    p.add_argument("--preset", default="rahman2011-optimize", help="an optimize preset (default rahman2011-optimize)")
    p.add_argument("--box", help="the box size searched (default: the preset's first)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=cmd_optimize_check)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "simulate":
        return cmd_simulate(argparse.Namespace(), argv[1:])
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        code = args.func(args)
        sys.stdout.flush()  # here, where a closed pipe is caught below, not at exit
        return code
    except InsecureSettings as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # the reader went away (`assistlab analyze --json | head`): stop quietly, as the
        # Python docs advise, with stdout pointed at /dev/null so the exit flush cannot fail
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except Exception as exc:  # every error to stderr with a non-zero exit, no traceback
        from app.errors import AppError

        if isinstance(exc, AppError):
            print(f"error: {exc.message}", file=sys.stderr)
            return 1
        from app.backup import BackupError

        if isinstance(exc, BackupError):
            print(f"error: {exc}", file=sys.stderr)
            return 1
        from pydantic import ValidationError
        from sqlalchemy.exc import OperationalError

        if isinstance(exc, ValidationError):
            from app.validation import describe_errors

            for e in describe_errors(list(exc.errors())):
                print(f"error: {e['msg']}", file=sys.stderr)
            return 1
        if isinstance(exc, OperationalError):
            print(f"error: database: {exc.orig}. Did you run `assistlab migrate`?", file=sys.stderr)
            return 1
        raise


if __name__ == "__main__":
    raise SystemExit(main())
