"""The browser side of the server: templates, static files, page auth and HTML errors.

Each domain's pages live beside its JSON API (``app/<domain>/pages.py``): a second thin
router over the same services. This package holds what they share.
"""

from __future__ import annotations

from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles

from app.web.templating import STATIC_DIR


def install_pages(app: FastAPI) -> None:
    """Mount ``/static``, the HTML error handling and the dashboard's page routers."""
    from app.accounts.pages import router as accounts_pages
    from app.experiments.pages import router as experiments_pages
    from app.sessions.pages import router as sessions_pages
    from app.subjects.pages import router as subjects_pages
    from app.web.errors import install_page_errors

    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
    install_page_errors(app)
    for router in (accounts_pages, experiments_pages, subjects_pages, sessions_pages):
        app.include_router(router)
