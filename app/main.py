"""The FastAPI application: routers, error handlers, security headers, lifespan."""

from __future__ import annotations

import logging
from contextlib import asynccontextmanager

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse
from pydantic import ValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException

from app import __version__
from app.config import Settings, get_settings
from app.db import Database
from app.errors import AppError, TooManyRequests
from app.protocols import AnswerRejected, ProtocolError
from app.validation import describe_errors

log = logging.getLogger("assistlab")

SECURITY_HEADERS = {
    "Content-Security-Policy": (
        "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
        "connect-src 'self'; frame-ancestors 'none'; base-uri 'self'; form-action 'self'"
    ),
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "same-origin",
    "X-Frame-Options": "DENY",
}


def _error_body(message: str, code: str, errors: list[dict] | None = None) -> dict:
    return {"detail": message, "code": code, "errors": errors or []}


def _validation_response(errors: list[dict]) -> JSONResponse:
    described = describe_errors(errors)
    message = "; ".join(e["msg"] for e in described) or "invalid request"
    return JSONResponse(_error_body(message, "validation_error", described), status_code=422)


def install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(AppError)
    async def _app_error(request: Request, exc: AppError) -> JSONResponse:
        errors = [{"loc": [exc.field], "field": exc.field, "msg": exc.message, "type": exc.code}] if exc.field else []
        headers = {}
        if isinstance(exc, TooManyRequests):
            headers["Retry-After"] = str(exc.retry_after)
        if exc.status_code == 401:
            headers["WWW-Authenticate"] = "Bearer"
        return JSONResponse(_error_body(exc.message, exc.code, errors), status_code=exc.status_code, headers=headers)

    @app.exception_handler(RequestValidationError)
    async def _request_validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        return _validation_response(list(exc.errors()))

    @app.exception_handler(ValidationError)
    async def _model_validation(request: Request, exc: ValidationError) -> JSONResponse:
        return _validation_response(list(exc.errors()))

    @app.exception_handler(AnswerRejected)
    async def _answer_rejected(request: Request, exc: AnswerRejected) -> JSONResponse:
        msg = f"{exc.field} {exc.rule}"
        return JSONResponse(_error_body(msg, "invalid", [{"loc": [exc.field], "field": exc.field, "msg": msg, "type": "invalid"}]), status_code=422)

    @app.exception_handler(ProtocolError)
    async def _protocol_error(request: Request, exc: ProtocolError) -> JSONResponse:
        return JSONResponse(_error_body(str(exc), "invalid"), status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        return JSONResponse(_error_body(str(exc.detail), "http_error"), status_code=exc.status_code,
                            headers=getattr(exc, "headers", None))

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return JSONResponse(_error_body("internal error; it has been logged", "internal_error"), status_code=500)


class BodySizeLimit:
    """Refuse request bodies over the limit (413) before they are read into memory."""

    def __init__(self, app, max_bytes: int):
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.max_bytes:
            return await _too_large(send, self.max_bytes)
        seen = 0

        async def limited_receive():
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    raise _BodyTooLarge()
            return message

        try:
            await self.app(scope, limited_receive, send)
        except _BodyTooLarge:
            await _too_large(send, self.max_bytes)


class _BodyTooLarge(Exception):
    pass


async def _too_large(send, limit: int) -> None:
    import json

    body = json.dumps(_error_body(f"request body must be at most {limit} bytes", "payload_too_large")).encode()
    await send({"type": "http.response.start", "status": 413,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
    await send({"type": "http.response.body", "body": body})


def create_app(settings: Settings | None = None, *, database: Database | None = None) -> FastAPI:
    """Build the application for ``settings`` (default: from the environment)."""
    from app.accounts.security import configure_password_hashing

    settings = settings or get_settings()
    secret_key = settings.resolved_secret_key()
    configure_password_hashing(settings)
    database = database or Database(settings.database_url)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        from app.sessions.runner import TrialRunner

        app.state.runner = TrialRunner(database)
        app.state.runner.recover()
        try:
            yield
        finally:
            app.state.runner.shutdown()

    app = FastAPI(
        title="AssistLab",
        version=__version__,
        description="Psychophysics experiments on power-assist robots: protocols, subjects, "
        "counterbalanced sessions, trials on the rig or its simulation, responses, analysis.",
        lifespan=lifespan,
        # Swagger UI and ReDoc load scripts from a CDN and inline: lab PCs are often
        # offline and our CSP forbids both. The schema itself is at /openapi.json.
        docs_url=None,
        redoc_url=None,
    )
    app.state.settings = settings
    app.state.database = database
    app.state.secret_key = secret_key
    install_error_handlers(app)

    @app.middleware("http")
    async def security_headers(request: Request, call_next):
        response = await call_next(request)
        for name, value in SECURITY_HEADERS.items():
            response.headers.setdefault(name, value)
        return response

    app.add_middleware(BodySizeLimit, max_bytes=settings.max_body_bytes)

    from app.accounts.router import api_router as accounts_router
    from app.experiments.router import router as experiments_router
    from app.sessions.router import router as sessions_router
    from app.subjects.router import router as subjects_router

    for router in (accounts_router, experiments_router, subjects_router, sessions_router):
        app.include_router(router)

    @app.get("/healthz", tags=["meta"])
    def healthz() -> dict:
        return {"status": "ok", "version": __version__}

    @app.get("/", response_class=HTMLResponse, include_in_schema=False)
    def index() -> str:
        return (
            "<!doctype html><html lang=en><meta charset=utf-8><title>AssistLab</title>"
            "<h1>AssistLab</h1><p>The experiment server is running. "
            "The JSON API is documented in OpenAPI at <a href=/openapi.json>/openapi.json</a>.</p>"
        )

    return app
