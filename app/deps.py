"""Request dependencies shared by every router: the database session (one transaction per request)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Path, Request
from sqlalchemy.orm import Session

from app.db import Database

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})


def get_database(request: Request) -> Database:
    return request.app.state.database


def get_db(request: Request) -> Iterator[Session]:
    """The request's session: commit after the handler returns, roll back if it raised.

    ``scope="function"`` (below) makes FastAPI run the commit before the response is
    sent, so a client is never told "stored" about a transaction that then failed.
    """
    database: Database = request.app.state.database
    with database.unit_of_work(write=request.method not in SAFE_METHODS) as session:
        yield session


DbSession = Annotated[Session, Depends(get_db, scope="function")]

# Every id in a path: positive and within a 32-bit signed integer, so an absurd id is a
# 422 naming the parameter, never a database overflow.
EntityId = Annotated[int, Path(ge=1, le=2**31 - 1)]
