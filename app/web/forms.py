"""Form helpers: pydantic's errors as messages by form field, in the API's 422 wording."""

from __future__ import annotations

from collections.abc import Callable

from pydantic import ValidationError

from app.errors import AppError
from app.validation import describe_errors


def field_errors(
    exc: ValidationError | AppError, to_field: Callable[[str], str] = lambda f: f.split(".")[0]
) -> dict[str, list[str]]:
    """``{"name": ["name must be at least 1 characters"], ...}``; ``to_field`` maps an
    error's dotted path to the form field that shows it (default: its first part)."""
    if isinstance(exc, AppError):
        items = [{"field": exc.field or "form", "msg": exc.message}]
    else:
        items = describe_errors(list(exc.errors()))
    out: dict[str, list[str]] = {}
    for item in items:
        out.setdefault(to_field(item["field"]), []).append(item["msg"])
    return out


def blank_to_none(value: str | None) -> str | None:
    value = (value or "").strip()
    return value or None
