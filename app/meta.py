"""Routes about the server itself: ``GET /healthz``."""

from __future__ import annotations

from app import __version__
from app.deps import make_router

router = make_router(tags=["meta"])


@router.get("/healthz")
async def healthz() -> dict:
    # async: it does no I/O, so it answers from the event loop and never queues for a
    # thread-pool slot behind a burst of requests (a health check must stay quick then)
    return {"status": "ok", "version": __version__}
