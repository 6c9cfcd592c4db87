"""The `assistlab` command: serve, migrate, demo, accounts, members, audit, backup, simulate, analyze, report, export, import."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from app.config import InsecureSettings, get_settings


def _database():
    from app.db import Database
    from app.storage import ensure_private_database

    ensure_private_database(get_settings().database_url)  # a new SQLite file is created 0600
    return Database(get_settings().database_url)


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


def cmd_audit_verify(args: argparse.Namespace) -> int:
    from app.audit.service import verify

    with _database().unit_of_work(write=False) as db:
        report = verify(db)
    if report.ok:
        print(f"audit chain ok: {report.checked} events verified")
        return 0
    print(
        f"audit chain BROKEN at event {report.broken_seq}: {report.reason} "
        f"({report.checked} events before it verified)",
        file=sys.stderr,
    )
    return 1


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
        result = analyze(db, experiment, compare_with=other, include_pilots=args.include_pilots).as_json()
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
        with _database().unit_of_work() as db, open(args.file, encoding="utf-8-sig", newline="") as lines:
            result = import_long(
                db,
                args.experiment,
                lines,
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
    v = audit_sub.add_parser("verify", help="verify the hash chain; report the first broken link")
    v.set_defaults(func=cmd_audit_verify)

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
    p.set_defaults(func=cmd_analyze)

    p = sub.add_parser("report", help="write the self-contained HTML report")
    p.add_argument("experiment", help="id or name")
    p.add_argument("--out", required=True, help="the HTML file to write")
    p.add_argument("--trials", help="trial ids for the trajectories, e.g. 1,2 (default: first of each box)")
    p.add_argument("--compare", help="another experiment (id or name): Tables 6-7")
    p.add_argument("--include-pilots", action="store_true", help="analyse the pilot sessions too")
    p.set_defaults(func=cmd_report)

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
