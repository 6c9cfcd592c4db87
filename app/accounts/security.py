"""Credential primitives: argon2id password hashing, random tokens, their digests, CSRF tokens."""

from __future__ import annotations

import hashlib
import hmac
import re
import secrets

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError

from app.config import Settings, get_settings

SESSION_COOKIE = "assistlab_session"
CSRF_COOKIE = "assistlab_csrf"
CSRF_HEADER = "X-CSRF-Token"
CSRF_FORM_FIELD = "csrf_token"

API_TOKEN_PREFIX = "al_"
TOKEN_DISPLAY_CHARS = 10

# OWASP ASVS 2.1.1/2.1.2 as specified for AssistLab: at least 8, at most 64 characters,
# counted as Unicode characters, no composition rules, never truncated.
PASSWORD_MIN_LENGTH = 8
PASSWORD_MAX_LENGTH = 64
# Checked on the name as typed (ASCII letters of either case), stored lower-cased; checking
# before lower-casing keeps look-alikes such as the Kelvin sign (lower() == "k") out.
USERNAME_RE = re.compile(r"^[A-Za-z0-9._-]{3,64}$")
USERNAME_RULE = "must be 3 to 64 characters of a-z, 0-9, '.', '_' or '-'"

# argon2-cffi's defaults are RFC 9106's low-memory profile (argon2id, t=3, m=64 MiB,
# p=4), above OWASP's minimum (m=19 MiB, t=2, p=1).
PRODUCTION_HASHER = PasswordHasher()
# Tests hash many passwords; cheap parameters keep the suite fast. Never used otherwise.
TEST_HASHER = PasswordHasher(time_cost=1, memory_cost=256, parallelism=1)

_hasher: PasswordHasher | None = None
_dummy_hashes: dict[int, str] = {}


def configure_password_hashing(settings: Settings) -> None:
    """Choose the hasher for this process: cheap only when ``environment == "test"``."""
    global _hasher
    _hasher = TEST_HASHER if settings.environment == "test" else PRODUCTION_HASHER


def password_hasher() -> PasswordHasher:
    """The process's hasher (configured at start-up, else chosen from ``get_settings()``)."""
    if _hasher is None:
        configure_password_hashing(get_settings())
    assert _hasher is not None
    return _hasher


def hash_password(password: str) -> str:
    return password_hasher().hash(password)


def verify_password(password_hash: str, password: str) -> bool:
    """True if ``password`` matches; a malformed stored hash counts as a mismatch."""
    try:
        return password_hasher().verify(password_hash, password)
    except (VerificationError, InvalidHashError):
        return False


def needs_rehash(password_hash: str) -> bool:
    """True when the stored hash was made with other parameters than the current ones."""
    try:
        return password_hasher().check_needs_rehash(password_hash)
    except InvalidHashError:
        return True


def dummy_hash() -> str:
    """A hash of a random secret with the current parameters.

    Verified against for unknown usernames, so they cost as much time as known ones.
    """
    hasher = password_hasher()
    key = id(hasher)
    if key not in _dummy_hashes:
        _dummy_hashes[key] = hasher.hash(secrets.token_urlsafe(16))
    return _dummy_hashes[key]


def password_policy_violation(password: str) -> str | None:
    """The rule ``password`` breaks (e.g. "must be at least 8 characters"), or None."""
    if len(password) < PASSWORD_MIN_LENGTH:
        return f"must be at least {PASSWORD_MIN_LENGTH} characters"
    if len(password) > PASSWORD_MAX_LENGTH:
        return f"must be at most {PASSWORD_MAX_LENGTH} characters"
    return None


def normalize_username(username: str) -> str:
    """Usernames are case-insensitive: stored and looked up lower-cased."""
    return username.lower()


def username_is_valid(username: str) -> bool:
    """True if ``username`` (as typed, before lower-casing) follows the rule."""
    return USERNAME_RE.fullmatch(username) is not None


def new_session_token() -> str:
    return secrets.token_urlsafe(32)


def new_api_token() -> str:
    return API_TOKEN_PREFIX + secrets.token_urlsafe(32)


def token_digest(token: str) -> str:
    """SHA-256 hex of a high-entropy token: what the database stores instead of the token."""
    return hashlib.sha256(token.encode()).hexdigest()


def csrf_token_for(secret_key: str, session_token: str) -> str:
    """The session's CSRF token: HMAC-SHA256(secret_key, session token); nothing stored."""
    return hmac.new(secret_key.encode(), session_token.encode(), hashlib.sha256).hexdigest()


def csrf_token_matches(secret_key: str, session_token: str, given: str | None) -> bool:
    if not given:
        return False
    return hmac.compare_digest(csrf_token_for(secret_key, session_token), given)
