"""Request dependencies shared by every router: the database session (one transaction per request)."""

from __future__ import annotations

import functools
import inspect
from collections.abc import AsyncIterator, Callable
from contextlib import AbstractContextManager
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Path, Request
from fastapi.routing import APIRoute
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool
from starlette.responses import StreamingResponse

from app.db import Database

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})


def get_database(request: Request) -> Database:
    return request.app.state.database


def read_transaction(request: Request) -> AbstractContextManager[Session]:
    """A short read transaction of its own, beside the request's session: for work that
    must be done before the request's write transaction begins (on SQLite its first
    statement takes the writers' turn), e.g. CPU work prepared from what it reads."""
    database: Database = request.app.state.database
    return database.unit_of_work(write=False)


async def get_db(request: Request) -> AsyncIterator[Session]:
    """The request's session: commit after the handler returns, roll back if it raised.

    ``scope="function"`` (below) makes FastAPI run the commit before the response is
    sent, so a client is never told "stored" about a transaction that then failed.

    The transaction itself is committed by the handler, in its own thread, the moment it
    returns (`UnitOfWorkRoute`); what is left here is closing the session, which does no
    I/O then, so it runs on the event loop instead of costing two more hand-offs to the
    thread pool per request. A transaction still open here (a dependency read but the
    handler took no session, or a streamed response) is committed in the thread pool, and
    so is the rollback after an error.
    """
    database: Database = request.app.state.database
    session = database.session(write=request.method not in SAFE_METHODS)
    try:
        yield session
    except BaseException:
        await run_in_threadpool(_rollback_and_close, session)
        raise
    if session.in_transaction():
        try:
            await run_in_threadpool(session.commit)
        except BaseException:
            await run_in_threadpool(_rollback_and_close, session)
            raise
    session.close()


def _rollback_and_close(session: Session) -> None:
    try:
        session.rollback()
    finally:
        session.close()


DbSession = Annotated[Session, Depends(get_db, scope="function")]


def _commit_in_handler(endpoint: Callable[..., Any]) -> Callable[..., Any]:
    # A plain-def handler ends its transaction itself, in its own thread, the moment it
    # returns: a write is committed, a read is ended (unless the response streams: a
    # streamed export keeps reading in its one snapshot after the handler has returned).
    # get_db then only closes the session, on the event loop. On SQLite the writers' turn,
    # taken at a write transaction's first statement, so ends with the handler instead of
    # after the event loop has scheduled a teardown in the thread pool: under the lab load
    # that hand-off held the turn for milliseconds while the next writer waited.
    if inspect.iscoroutinefunction(endpoint):
        return endpoint

    @functools.wraps(endpoint)
    def handler(*args: Any, **kwargs: Any) -> Any:
        result = endpoint(*args, **kwargs)
        streaming = isinstance(result, StreamingResponse)
        for value in kwargs.values():
            if isinstance(value, Session) and value.in_transaction() and (value.info.get("write") or not streaming):
                value.commit()
        return result

    return handler


class UnitOfWorkRoute(APIRoute):
    """Every route of the app: its handler commits its write transaction (`_commit_in_handler`)."""

    def __init__(self, path: str, endpoint: Callable[..., Any], **kwargs: Any) -> None:
        super().__init__(path, _commit_in_handler(endpoint), **kwargs)


def make_router(**kwargs: Any) -> APIRouter:
    """An ``APIRouter`` whose routes are `UnitOfWorkRoute` (every router of the app is made here)."""
    return APIRouter(route_class=UnitOfWorkRoute, **kwargs)


# Every id in a path: positive and within a 32-bit signed integer, so an absurd id is a
# 422 naming the parameter, never a database overflow.
EntityId = Annotated[int, Path(ge=1, le=2**31 - 1)]
