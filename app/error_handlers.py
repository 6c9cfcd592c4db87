"""The JSON error responses: every error body is ``{"detail", "code", "errors"}``."""

from __future__ import annotations

import logging

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import ValidationError
from sqlalchemy.exc import OperationalError
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.errors import AppError, ServiceBusy, TooManyRequests
from app.protocols import AnswerRejected, ProtocolError
from app.validation import describe_errors

log = logging.getLogger("assistlab")


# SQLSTATE of a statement that gave up waiting for a lock (PostgreSQL's lock_timeout).
LOCK_NOT_AVAILABLE = "55P03"


def error_body(message: str, code: str, errors: list[dict] | None = None) -> dict:
    return {"detail": message, "code": code, "errors": errors or []}


def _validation_response(errors: list[dict]) -> JSONResponse:
    described = describe_errors(errors)
    message = "; ".join(e["msg"] for e in described) or "invalid request"
    return JSONResponse(error_body(message, "validation_error", described), status_code=422)


# Every error body is ``{"detail", "code", "errors"}`` (above); FastAPI documents its own
# 422 body (``detail`` a list) for every route instead, so clients and schema checkers
# would be told the wrong shape. Both component schemas are replaced with ours.
ERROR_BODY_SCHEMA = {
    "title": "ErrorBody",
    "type": "object",
    "required": ["detail", "code", "errors"],
    "properties": {
        "detail": {"type": "string", "title": "Detail"},
        "code": {"type": "string", "title": "Code"},
        "errors": {"type": "array", "items": {"$ref": "#/components/schemas/ValidationError"}, "title": "Errors"},
    },
}
ERROR_ITEM_SCHEMA = {
    "title": "ErrorItem",
    "type": "object",
    "required": ["loc", "field", "msg", "type"],
    "properties": {
        "loc": {"type": "array", "items": {"anyOf": [{"type": "string"}, {"type": "integer"}]}, "title": "Location"},
        "field": {"type": "string", "title": "Field"},
        "msg": {"type": "string", "title": "Message"},
        "type": {"type": "string", "title": "Error Type"},
    },
}


def _documenterror_body(app: FastAPI) -> None:
    default_openapi = app.openapi

    def openapi() -> dict:
        schema = default_openapi()  # cached on app.openapi_schema; the edit below is idempotent
        components = schema.setdefault("components", {}).setdefault("schemas", {})
        if "HTTPValidationError" in components:
            components["HTTPValidationError"] = ERROR_BODY_SCHEMA
            components["ValidationError"] = ERROR_ITEM_SCHEMA
        return schema

    app.openapi = openapi


def install_error_handlers(app: FastAPI) -> None:
    _documenterror_body(app)

    @app.exception_handler(AppError)
    async def _app_error(request: Request, exc: AppError) -> JSONResponse:
        errors = [{"loc": [exc.field], "field": exc.field, "msg": exc.message, "type": exc.code}] if exc.field else []
        headers = {}
        if isinstance(exc, (TooManyRequests, ServiceBusy)):
            headers["Retry-After"] = str(exc.retry_after)
        if exc.status_code == 401:
            headers["WWW-Authenticate"] = "Bearer"
        return JSONResponse(error_body(exc.message, exc.code, errors), status_code=exc.status_code, headers=headers)

    @app.exception_handler(RequestValidationError)
    async def _request_validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        return _validation_response(list(exc.errors()))

    @app.exception_handler(ValidationError)
    async def _model_validation(request: Request, exc: ValidationError) -> JSONResponse:
        return _validation_response(list(exc.errors()))

    @app.exception_handler(AnswerRejected)
    async def _answer_rejected(request: Request, exc: AnswerRejected) -> JSONResponse:
        msg = f"{exc.field} {exc.rule}"
        return JSONResponse(
            error_body(msg, "invalid", [{"loc": [exc.field], "field": exc.field, "msg": msg, "type": "invalid"}]),
            status_code=422,
        )

    @app.exception_handler(ProtocolError)
    async def _protocol_error(request: Request, exc: ProtocolError) -> JSONResponse:
        return JSONResponse(error_body(str(exc), "invalid"), status_code=422)

    @app.exception_handler(OperationalError)
    async def _database_error(request: Request, exc: OperationalError) -> JSONResponse:
        if "database is locked" in str(exc.orig):  # SQLite's busy timeout, from a writer outside the gate
            return await _app_error(
                request,
                ServiceBusy(
                    "the database is busy: a write waited past its timeout; nothing was stored, retry the request"
                ),
            )
        if getattr(exc.orig, "sqlstate", None) == LOCK_NOT_AVAILABLE:  # PostgreSQL's lock_timeout (app.db)
            return await _app_error(
                request,
                ServiceBusy(
                    "the database is busy: another transaction held what this request needs past the busy "
                    "timeout; nothing was stored, retry the request"
                ),
            )
        return await _unexpected(request, exc)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        return JSONResponse(
            error_body(str(exc.detail), "http_error"),
            status_code=exc.status_code,
            headers=getattr(exc, "headers", None),
        )

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return JSONResponse(error_body("internal error; it has been logged", "internal_error"), status_code=500)
