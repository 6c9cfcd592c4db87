"""The `assistlab` command: serve, migrate, demo, accounts, audit, simulate."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from app.config import InsecureSettings, get_settings


def _database():
    from app.db import Database

    return Database(get_settings().database_url)


def cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    settings = get_settings()
    settings.resolved_secret_key()  # refuse a bad key here, before workers start
    uvicorn.run("app.main:create_app", factory=True, host=args.host, port=args.port, workers=args.workers,
                proxy_headers=True, log_level=args.log_level)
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
    from app.accounts import service

    with _database().unit_of_work() as db:
        _token, plaintext = service.create_api_token(db, args.name, name=args.label, actor="cli")
    print(plaintext)
    return 0


def cmd_audit_verify(args: argparse.Namespace) -> int:
    from app.audit.service import verify

    with _database().unit_of_work(write=False) as db:
        report = verify(db)
    if report.ok:
        print(f"audit chain ok: {report.checked} events verified")
        return 0
    print(f"audit chain BROKEN at event {report.broken_seq}: {report.reason} "
          f"({report.checked} events before it verified)", file=sys.stderr)
    return 1


def cmd_backup(args: argparse.Namespace) -> int:
    from app.backup import backup

    path = backup(get_settings().database_url, args.path)
    print(f"backup written to {path}")
    return 0


def cmd_restore(args: argparse.Namespace) -> int:
    from app.backup import restore

    restore(get_settings().database_url, args.path)
    print(f"database restored from {args.path}; run `assistlab audit verify` to check it")
    return 0


def cmd_simulate(args: argparse.Namespace, rest: list[str]) -> int:
    from sim_backend.cli import main as simulate_main

    return simulate_main(rest)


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
    p.set_defaults(func=cmd_create_token)

    p = sub.add_parser("audit", help="audit log tools")
    audit_sub = p.add_subparsers(dest="audit_command", required=True)
    v = audit_sub.add_parser("verify", help="verify the hash chain; report the first broken link")
    v.set_defaults(func=cmd_audit_verify)

    p = sub.add_parser("backup", help="write a consistent copy of the database while it is in use")
    p.add_argument("path", type=Path)
    p.set_defaults(func=cmd_backup)

    p = sub.add_parser("restore", help="replace the database with a backup (stop the server first)")
    p.add_argument("path", type=Path)
    p.set_defaults(func=cmd_restore)

    sub.add_parser("simulate", help="simulate one trial (see `assistlab simulate --help`)", add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "simulate":
        return cmd_simulate(argparse.Namespace(), argv[1:])
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except InsecureSettings as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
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
