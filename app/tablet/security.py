"""Credential primitives of the tablet: pairing codes and tokens, the device cookie, its CSRF token."""

from __future__ import annotations

import datetime as dt
import secrets

from app.accounts.security import csrf_token_for, new_session_token, token_digest

__all__ = [
    "CODE_ALPHABET",
    "CODE_LENGTH",
    "DEVICE_COOKIE",
    "DEVICE_TOUCH_INTERVAL",
    "PAIRING_TTL",
    "device_csrf_token",
    "new_device_token",
    "new_pairing_code",
    "new_pairing_token",
    "normalize_code",
    "token_digest",
]

DEVICE_COOKIE = "assistlab_tablet"
# Without 0/O, 1/I: a code read off the experimenter's screen is typed without doubt.
CODE_ALPHABET = "ABCDEFGHJKLMNPQRSTUVWXYZ23456789"
CODE_LENGTH = 6
PAIRING_TTL = dt.timedelta(minutes=10)
# The tablet polls every 0.5–2.5 s; its last_seen_at is rewritten at most this often.
DEVICE_TOUCH_INTERVAL = dt.timedelta(seconds=5)


def new_pairing_token() -> str:
    return secrets.token_urlsafe(32)


def new_pairing_code() -> str:
    return "".join(secrets.choice(CODE_ALPHABET) for _ in range(CODE_LENGTH))


def normalize_code(typed: str) -> str:
    """A code as typed (any case, with spaces or dashes) in its stored form."""
    return "".join(ch for ch in typed.upper() if ch not in " -\t")[:20]


def new_device_token() -> str:
    return new_session_token()


def device_csrf_token(secret_key: str, device_token: str) -> str:
    """The tablet's CSRF token (HMAC of its device token, like a login session's)."""
    return csrf_token_for(secret_key, "tablet:" + device_token)
