"""Fixtures for the accounts tests: the real app on a fresh database, with a low login limit."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from app.accounts import service
from app.config import Settings

SECRET_KEY = "x" * 48
PASSWORD = "correct horse battery"


@pytest.fixture
def settings(database_url, tmp_path) -> Settings:
    return Settings(
        database_url=database_url,
        environment="test",
        data_dir=tmp_path,
        secret_key=SECRET_KEY,
        login_max_failures=3,
        login_address_max_failures=6,
        login_window_seconds=60,
    )


@pytest.fixture
def accounts_app(app) -> FastAPI:
    """The real application (tests/conftest.py), with this module's settings."""
    return app


@pytest.fixture
def client(accounts_app) -> Iterator[TestClient]:
    with TestClient(accounts_app, base_url="http://testserver") as test_client:
        yield test_client


@dataclass
class Account:
    id: int
    username: str
    password: str
    role: str


@pytest.fixture
def make_user(database):
    """Create a user through the service, as the CLI does."""

    def make(username: str = "alice", role: str = "experimenter", password: str = PASSWORD) -> Account:
        with database.unit_of_work() as db:
            user = service.create_user(db, username, password, role, actor="cli")
            return Account(user.id, user.username, password, role)

    return make


@pytest.fixture
def login(client):
    """Log ``account`` in on ``client``; returns the CSRF token."""

    def do_login(account: Account) -> str:
        response = client.post("/api/v1/auth/login", json={"username": account.username, "password": account.password})
        assert response.status_code == 200, response.text
        return response.json()["csrf_token"]

    return do_login
