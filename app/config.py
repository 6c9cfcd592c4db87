"""Settings from the environment (prefix ASSISTLAB_), with a guarded secret key."""

from __future__ import annotations

import os
import secrets
import time
from functools import lru_cache
from pathlib import Path
from typing import Literal

from pydantic import Field, SecretStr
from pydantic_settings import BaseSettings, SettingsConfigDict

# Values that must never sign cookies outside development: the ones in our own examples
# (docker-compose, README) and the usual placeholders.
KNOWN_DEFAULT_SECRETS = frozenset(
    {
        "",
        "changeme",
        "change-me",
        "change-me-in-production",
        "secret",
        "dev",
        "development",
        "assistlab",
        "please-change-me",
    }
)


class InsecureSettings(RuntimeError):
    """Raised at start-up when the configuration is unsafe for the environment."""


class Settings(BaseSettings):
    """AssistLab configuration; every field is read from ``ASSISTLAB_<NAME>``."""

    model_config = SettingsConfigDict(env_prefix="ASSISTLAB_", extra="ignore")

    database_url: str = "sqlite:///./var/assistlab.db"
    secret_key: SecretStr | None = None
    # The key of the audit chain's HMACs; unset: a random key in DATA_DIR/audit_key (0600).
    # It lives outside the database so that whoever can write the database cannot forge
    # the chain; back it up apart from the database backups.
    audit_key: SecretStr | None = None
    data_dir: Path = Path("./var")
    environment: Literal["development", "production", "test"] = "development"
    # Cookies get the Secure flag when the request arrived over https (directly or via a
    # proxy that sets X-Forwarded-Proto); force it on with ASSISTLAB_SECURE_COOKIES=true.
    secure_cookies: bool = False
    session_hours: float = Field(default=12.0, gt=0)
    # A login session unused this long ends (beside the absolute session_hours).
    session_idle_minutes: float = Field(default=60.0, gt=0)
    # Wrong passwords for one username from one address before each further attempt from
    # there waits: 1 s, then 2, 4, ... up to login_max_delay_seconds (never a lockout: the
    # right password from another address still works). Counted over login_window_seconds.
    login_max_failures: int = Field(default=3, ge=1)
    login_max_delay_seconds: int = Field(default=900, ge=1)
    login_window_seconds: int = Field(default=900, ge=1)
    # Wrong passwords from one address, any usernames, before its attempts wait likewise.
    login_address_max_failures: int = Field(default=50, ge=1)
    # Successful sign-ins a minute per username and per address (each costs an argon2 hash).
    login_max_successes_per_minute: int = Field(default=20, ge=1)
    # Wrong pairing codes per address, and from all addresses together, per login window.
    pairing_max_failures: int = Field(default=10, ge=1)
    pairing_max_failures_global: int = Field(default=100, ge=1)
    # Proxies whose X-Forwarded-For / X-Forwarded-Proto are believed: a comma-separated list
    # of addresses or networks (e.g. "127.0.0.1" for a reverse proxy on this host). Empty:
    # none, the connection's own address counts.
    trusted_proxies: str = ""
    max_body_bytes: int = Field(default=5 * 1024 * 1024, ge=1024)
    # SQLite: how long a write waits for its turn (behind other writers, other processes,
    # a CLI import) before the request is answered 503 with nothing stored.
    busy_timeout_s: float = Field(default=10.0, gt=0, le=300)
    # A trial still "running" this long after its planned end was lost (server restart,
    # rig process killed): it is faulted so it can be re-run.
    stale_run_grace_s: float = Field(default=15.0, ge=0)
    # Where trials run: "sim" the instant simulation (tests, dry runs); "sim-paced" the
    # simulation in real time in a process of its own (a live trace, as on a real rig);
    # "udp" a real rig through its UDP bridge at RIG_HOST:RIG_PORT.
    rig: Literal["sim", "sim-paced", "udp"] = "sim"
    rig_host: str = "127.0.0.1"
    rig_port: int = Field(default=5005, ge=1, le=65535)
    # Power analyses run on this Dask scheduler (tcp://host:8786); unset: an embedded local
    # cluster of POWER_WORKERS processes (default: one per core; 0: in the server process).
    dask_scheduler: str | None = None
    power_workers: int | None = Field(default=None, ge=0, le=256)

    def resolved_secret_key(self) -> str:
        """Return the signing key: the configured one, else one generated into DATA_DIR.

        Outside development a missing or known-default key is refused, so a department
        install never runs on a key that someone else can read in our examples.
        """
        if self.secret_key is not None:
            value = self.secret_key.get_secret_value()
            if self.environment != "development" and value.strip().lower() in KNOWN_DEFAULT_SECRETS:
                raise InsecureSettings(
                    "ASSISTLAB_SECRET_KEY is a known default value; set a random secret "
                    "(e.g. `python -c 'import secrets; print(secrets.token_urlsafe(48))'`)"
                )
            if self.environment != "development" and len(value) < 32:
                raise InsecureSettings("ASSISTLAB_SECRET_KEY must be at least 32 characters")
            return value
        path = self.data_dir / "secret_key"
        if path.exists():
            return path.read_text().strip()
        self.data_dir.mkdir(parents=True, exist_ok=True)
        value = secrets.token_urlsafe(48)
        path.write_text(value + "\n")
        path.chmod(0o600)
        return value

    def resolved_audit_key(self) -> bytes:
        """Return the audit chain's key: ASSISTLAB_AUDIT_KEY, else DATA_DIR/audit_key.

        The file is created once, 0600, with 32 random bytes (hex); two processes starting
        together create it at most once (O_EXCL) and both read the same key.
        """
        if self.audit_key is not None:
            value = self.audit_key.get_secret_value().strip()
            if len(value) < 32:
                raise InsecureSettings("ASSISTLAB_AUDIT_KEY must be at least 32 characters")
            return value.encode()
        path = self.data_dir / "audit_key"
        if not path.exists():
            self.data_dir.mkdir(parents=True, exist_ok=True)
            try:
                fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            except FileExistsError:
                pass
            else:
                with os.fdopen(fd, "w") as f:
                    f.write(secrets.token_hex(32) + "\n")
        for _ in range(50):  # another process may have created it and not yet written it
            value = path.read_text().strip()
            if value:
                return value.encode()
            time.sleep(0.01)
        raise InsecureSettings(f"{path} is empty: delete it or set ASSISTLAB_AUDIT_KEY")


@lru_cache
def get_settings() -> Settings:
    """The process-wide settings (read once)."""
    return Settings()
