"""The FastAPI application: settings, database, middleware, error handlers, routes, lifespan."""

from __future__ import annotations

from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles

from app import __version__
from app.access_log import install_access_log_filter
from app.accounts.security import configure_password_hashing
from app.auth.service import configure_session_limits
from app.config import Settings, get_settings
from app.db import Database
from app.deps import UnitOfWorkRoute
from app.error_handlers import install_error_handlers
from app.lifespan import make_lifespan
from app.middleware import BodySizeLimit, RefuseNul, SecurityHeaders
from app.routes import router
from app.storage import ensure_private_database
from app.web.errors import install_page_errors
from app.web.templating import STATIC_DIR


def create_served_app() -> FastAPI:
    """The factory ``assistlab serve`` gives uvicorn: `create_app` with ``serving=True``.

    Each worker runs it after uvicorn has set up its logging: the access log's filter
    (no secrets in request lines) goes on here.
    """
    install_access_log_filter()
    return create_app(serving=True)


def create_app(settings: Settings | None = None, *, database: Database | None = None, serving: bool = False) -> FastAPI:
    """Build the application for ``settings`` (default: from the environment).

    ``serving`` (what ``assistlab serve`` builds in each worker, `create_served_app`):
    before the worker takes requests it loads the simulation kernels and freezes the
    objects of its start-up out of the garbage collector's view (`app.lifespan.prepare_worker`).
    """
    settings = settings or get_settings()
    app = FastAPI(
        title="AssistLab",
        version=__version__,
        description="Psychophysics experiments on power-assist robots: protocols, subjects, "
        "counterbalanced sessions, trials on the rig or its simulation, responses, analysis.",
        lifespan=make_lifespan(serving=serving),
        # Swagger UI and ReDoc load scripts from a CDN and inline: lab PCs are often
        # offline and our CSP forbids both. The schema itself is at /openapi.json.
        docs_url=None,
        redoc_url=None,
    )
    app.router.route_class = UnitOfWorkRoute
    bind(app, settings, database)
    install_error_handlers(app)
    install_page_errors(app)
    app.add_middleware(RefuseNul)  # inside the body limit (it reads whole bodies), under the headers
    app.add_middleware(SecurityHeaders)
    app.add_middleware(BodySizeLimit, max_bytes=settings.max_body_bytes)
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
    app.include_router(router)  # every route: app/routes.py
    return app


def bind(app: FastAPI, settings: Settings, database: Database | None = None) -> None:
    """Give ``app`` the settings and the database (default: opened from ``settings``) that
    its requests and its next lifespan use.

    The tests bind one app per process to each test's fresh database: FastAPI resolves
    an app's routes on its first request, which costs more than most tests. The request
    body limit (``max_body_bytes``) is the middleware's, fixed when the app is built.
    """
    secret_key = settings.resolved_secret_key()
    configure_password_hashing(settings)
    configure_session_limits(settings)
    ensure_private_database(settings.database_url)  # a new SQLite file is created 0600
    app.state.settings = settings
    app.state.database = database or Database(settings.database_url, busy_timeout_s=settings.busy_timeout_s)
    app.state.secret_key = secret_key
