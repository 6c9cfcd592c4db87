"""Typed business errors; each carries its HTTP status (422 stays for payload validation)."""

from __future__ import annotations


class AppError(Exception):
    """Base class: a rule of the domain was broken; the message is shown to the user."""

    status_code = 400
    code = "error"

    def __init__(self, message: str, *, field: str | None = None):
        super().__init__(message)
        self.message = message
        self.field = field


class NotFound(AppError):
    status_code = 404
    code = "not_found"


class Conflict(AppError):
    """The request is valid but the current state forbids it (e.g. trial not awaiting responses)."""

    status_code = 409
    code = "conflict"


class Invalid(AppError):
    """A business-rule violation on a well-formed payload; names the field and the rule."""

    status_code = 422
    code = "invalid"

    def __init__(self, field: str, rule: str):
        super().__init__(f"{field} {rule}", field=field)
        self.rule = rule


class Unauthorized(AppError):
    status_code = 401
    code = "unauthorized"


class Forbidden(AppError):
    status_code = 403
    code = "forbidden"


class TooManyRequests(AppError):
    status_code = 429
    code = "too_many_requests"

    def __init__(self, message: str, *, retry_after: int):
        super().__init__(message)
        self.retry_after = retry_after


class Unavailable(AppError):
    """A part of the server the request needs is not running (nothing was changed)."""

    status_code = 503
    code = "unavailable"


class ServiceBusy(AppError):
    """The database could not take this write in time (its writers queued past the busy
    timeout); nothing was stored and the request can be retried as it is."""

    status_code = 503
    code = "busy"

    def __init__(self, message: str, *, retry_after: int = 1):
        super().__init__(message)
        self.retry_after = retry_after
