"""Routes about the server itself: ``GET /healthz``."""

from __future__ import annotations

from app import __version__
from app.deps import make_router

router = make_router(tags=["meta"])


@router.get("/healthz")
def healthz() -> dict:
    return {"status": "ok", "version": __version__}
