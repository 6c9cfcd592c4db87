"""One transaction per request, ended by the handler in its own thread (`app.deps.UnitOfWorkRoute`),
and a write request's caller looked up outside the write transaction."""

from __future__ import annotations

import threading

import pytest
from fastapi.routing import APIRoute, iter_route_contexts
from sqlalchemy import text

from app.deps import UnitOfWorkRoute
from app.subjects.models import Subject


def test_every_route_of_the_app_ends_its_transaction_in_the_handler(app):
    routes = [ctx.original_route for ctx in iter_route_contexts(app.routes)]
    api_routes = [r for r in routes if isinstance(r, APIRoute)]
    assert len(api_routes) > 50
    plain = [r.path for r in api_routes if not isinstance(r, UnitOfWorkRoute)]
    assert plain == [], f"routes not made by app.deps.make_router: {plain}"


def test_a_write_is_committed_when_the_handler_returns_and_rolled_back_when_it_fails(api, database):
    r = api.post("/api/v1/subjects", json={"code": "S-UOW"})
    assert r.status_code == 201
    with database.unit_of_work(write=False) as s:  # another connection sees it
        assert s.query(Subject).filter_by(code="S-UOW").count() == 1
    r = api.post("/api/v1/subjects", json={"code": "S-UOW"})  # the duplicate fails in the handler
    assert r.status_code == 409
    with database.unit_of_work(write=False) as s:
        assert s.query(Subject).filter_by(code="S-UOW").count() == 1


def test_a_write_request_is_authenticated_without_waiting_for_the_write_lock(client, database, token):
    # Another writer holds SQLite's write lock (and the writers' turn) for the whole request.
    # A write request with a bad token is told 401 at once; with its caller looked up as the
    # first statement of its write transaction, it would have waited for the lock (and, past
    # the 10 s busy timeout, been a 503). A valid token's write then waits its turn as it must.
    if not database.is_sqlite:
        pytest.skip("SQLite's single writer lock; PostgreSQL writers do not take turns")
    holding, release = threading.Event(), threading.Event()

    def hold_the_lock():
        with database.unit_of_work() as s:
            s.execute(text("UPDATE users SET active = active"))
            holding.set()
            release.wait(30)

    holder = threading.Thread(target=hold_the_lock)
    holder.start()
    try:
        assert holding.wait(10)
        r = client.post("/api/v1/subjects", json={"code": "S-LOCK"}, headers={"Authorization": "Bearer al_nope"})
        assert r.status_code == 401
        assert holder.is_alive() and not release.is_set()  # answered while the lock was held
        writer = {}
        t = threading.Thread(
            target=lambda: writer.update(
                r=client.post("/api/v1/subjects", json={"code": "S-LOCK"}, headers={"Authorization": f"Bearer {token}"})
            )
        )
        t.start()
        t.join(0.5)
        assert t.is_alive()  # the valid write waits for its turn
    finally:
        release.set()
        holder.join(30)
    t.join(30)
    assert writer["r"].status_code == 201
