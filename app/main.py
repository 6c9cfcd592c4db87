"""The FastAPI application: routers, error handlers, security headers, lifespan."""

from __future__ import annotations

import logging
from contextlib import asynccontextmanager

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import ValidationError
from sqlalchemy.exc import OperationalError
from starlette.exceptions import HTTPException as StarletteHTTPException

from app import __version__
from app.config import Settings, get_settings
from app.db import Database
from app.deps import UnitOfWorkRoute
from app.errors import AppError, ServiceBusy, TooManyRequests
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


def _document_error_body(app: FastAPI) -> None:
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
    _document_error_body(app)

    @app.exception_handler(AppError)
    async def _app_error(request: Request, exc: AppError) -> JSONResponse:
        errors = [{"loc": [exc.field], "field": exc.field, "msg": exc.message, "type": exc.code}] if exc.field else []
        headers = {}
        if isinstance(exc, (TooManyRequests, ServiceBusy)):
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
        return JSONResponse(
            _error_body(msg, "invalid", [{"loc": [exc.field], "field": exc.field, "msg": msg, "type": "invalid"}]),
            status_code=422,
        )

    @app.exception_handler(ProtocolError)
    async def _protocol_error(request: Request, exc: ProtocolError) -> JSONResponse:
        return JSONResponse(_error_body(str(exc), "invalid"), status_code=422)

    @app.exception_handler(OperationalError)
    async def _database_error(request: Request, exc: OperationalError) -> JSONResponse:
        if "database is locked" in str(exc.orig):  # SQLite's busy timeout, from a writer outside the gate
            return await _app_error(
                request,
                ServiceBusy(
                    "the database is busy: a write waited past its timeout; nothing was stored, retry the request"
                ),
            )
        return await _unexpected(request, exc)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        return JSONResponse(
            _error_body(str(exc.detail), "http_error"),
            status_code=exc.status_code,
            headers=getattr(exc, "headers", None),
        )

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return JSONResponse(_error_body("internal error; it has been logged", "internal_error"), status_code=500)


class SecurityHeaders:
    """Add `SECURITY_HEADERS` to every HTTP response that does not set them itself.

    Plain ASGI rather than ``@app.middleware("http")``: Starlette's BaseHTTPMiddleware
    runs the app in a task of its own and streams the response through a queue, which
    costs every request time on the event loop.
    """

    _HEADERS = [(name.lower().encode(), value.encode()) for name, value in SECURITY_HEADERS.items()]

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)

        async def send_with_headers(message):
            if message["type"] == "http.response.start":
                headers = list(message.get("headers") or [])
                present = {name.lower() for name, _ in headers}
                headers += [(name, value) for name, value in self._HEADERS if name not in present]
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, send_with_headers)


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
        overflowed = started = False

        async def limited_receive():
            nonlocal seen, overflowed
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    overflowed = True
                    raise _BodyTooLarge()
            return message

        async def guarded_send(message):
            nonlocal started
            if overflowed:
                # The app may catch the overflow while it parses the body (FastAPI answers
                # 400 "error parsing the body"): a body streamed without Content-Length
                # must get the same 413 as one that declared its size.
                if message["type"] == "http.response.start" and not started:
                    started = True
                    await _too_large(send, self.max_bytes)
                return
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, limited_receive, guarded_send)
        except _BodyTooLarge:
            if not started:
                await _too_large(send, self.max_bytes)


class _BodyTooLarge(Exception):
    pass


async def _too_large(send, limit: int) -> None:
    import json

    body = json.dumps(_error_body(f"request body must be at most {limit} bytes", "payload_too_large")).encode()
    # Sent from outside the app (the limit wraps it), so the security headers are added here.
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
    headers += [(name.lower().encode(), value.encode()) for name, value in SECURITY_HEADERS.items()]
    await send({"type": "http.response.start", "status": 413, "headers": headers})
    await send({"type": "http.response.body", "body": body})


def _prepare_worker() -> None:
    """Warm this worker up before its first request.

    Measured under the lab load of `bench.load`: a worker's first trial loads the
    compiled kernels (0.8 s holding the GIL), its first page compiles the templates
    (up to 0.4 s), and a full garbage collection walks every object of the imported
    libraries (50–150 ms); each stalls all of the worker's requests, and a write among
    them holds the SQLite lock meanwhile, so the other workers' writes queue too.
    ``gc.freeze`` moves what exists after start-up into the permanent generation, so a
    full collection walks only what requests create.
    """
    import gc

    from app.sessions.rig import warm_up
    from app.web.templating import environment

    seconds = warm_up()
    for name in environment.list_templates(extensions=("html",)):
        environment.get_template(name)
    gc.collect()
    gc.freeze()
    log.info("worker ready: kernels loaded in %.2f s, %d start-up objects frozen", seconds, gc.get_freeze_count())


def lost_run_check_interval_s(settings: Settings) -> float:
    """How often each worker looks for lost trial runs: a third of the grace period
    (ASSISTLAB_STALE_RUN_GRACE_S), between 0.1 and 10 s."""
    return min(10.0, max(0.1, settings.stale_run_grace_s / 3))


def create_served_app() -> FastAPI:
    """The factory ``assistlab serve`` gives uvicorn: `create_app` with ``serving=True``."""
    return create_app(serving=True)


def create_app(settings: Settings | None = None, *, database: Database | None = None, serving: bool = False) -> FastAPI:
    """Build the application for ``settings`` (default: from the environment).

    ``serving`` (what ``assistlab serve`` builds in each worker, `create_served_app`):
    before the worker takes requests it loads the simulation kernels and freezes the
    objects of its start-up out of the garbage collector's view (see `_prepare_worker`).
    """
    from app.accounts.security import configure_password_hashing

    settings = settings or get_settings()
    secret_key = settings.resolved_secret_key()
    configure_password_hashing(settings)
    database = database or Database(settings.database_url)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        from app.sessions.rig import RigConfig
        from app.sessions.runner import TrialRunner

        # this lifespan's own runner: a second lifespan of the same app (tests) must not
        # leave the first runner's threads running when it ends
        runner = TrialRunner(database, config=RigConfig.from_settings(settings), data_dir=settings.data_dir)
        outer = getattr(app.state, "runner", None)
        app.state.runner = runner
        runner.recover()
        runner.start_watchdog(lost_run_check_interval_s(settings))
        if serving:
            _prepare_worker()
        try:
            yield
        finally:
            runner.shutdown()
            if getattr(app.state, "runner", None) is runner:
                # no trial is handed to a runner that has stopped: the app gets back the
                # runner of an outer lifespan, if one is still running, or none (503)
                app.state.runner = outer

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
    app.router.route_class = UnitOfWorkRoute  # the app's own routes (/healthz) too
    app.state.settings = settings
    app.state.database = database
    app.state.secret_key = secret_key
    install_error_handlers(app)

    app.add_middleware(SecurityHeaders)
    app.add_middleware(BodySizeLimit, max_bytes=settings.max_body_bytes)

    from app.accounts.router import api_router as accounts_router
    from app.experiments.router import router as experiments_router
    from app.sessions.router import router as sessions_router
    from app.subjects.router import router as subjects_router

    for router in (accounts_router, experiments_router, subjects_router, sessions_router):
        app.include_router(router)

    from app.tablet.pages import router as tablet_pages_router
    from app.tablet.router import router as tablet_router
    from app.tablet.router import tablet_api

    for router in (tablet_router, tablet_api, tablet_pages_router):  # the subject tablet (issue 4)
        app.include_router(router)

    from app.exports.router import router as exports_router
    from app.reports.router import router as reports_router

    for router in (exports_router, reports_router):  # analysis, report and exports (issue 5)
        app.include_router(router)

    @app.get("/healthz", tags=["meta"])
    def healthz() -> dict:
        return {"status": "ok", "version": __version__}

    from app.web import install_pages

    install_pages(app)

    return app
