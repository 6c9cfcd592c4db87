"""schemathesis over the whole OpenAPI, as an experimenter: no 5xx, every response matches its schema.

The app runs in-process on a fresh database that already holds an experiment, a subject, a
session and a run trial, so generated ids (schemathesis favours small ones) reach real rows
and not only 404s. Bounded: 10 valid and 5 invalid examples per operation, no deadline;
the invalid ones (negative mode) are checked for "no 5xx" only.
"""

from __future__ import annotations

from collections import Counter

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from hypothesis.errors import Unsatisfiable
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import content_type_conformance, response_schema_conformance

from app.accounts import service as accounts
from app.main import create_app
from tests.conftest import wait_for_trial
from tests.sessions.helpers import make_session, small_protocol

EXPERIMENTER = "fuzzer"


@pytest.fixture
def fuzz_app(settings, database):
    """The app with its lifespan running (trial runner) and some data to find."""
    app = create_app(settings, database=database)
    with database.unit_of_work() as db:
        accounts.create_user(db, EXPERIMENTER, "fuzz-password-123", "experimenter", actor="test")
        _t, token = accounts.create_api_token(db, EXPERIMENTER, name="seed", actor="test")
    with TestClient(app) as client:
        client.headers["Authorization"] = f"Bearer {token}"
        session = make_session(client, protocol=small_protocol())
        first = session["trials"][0]["id"]
        client.post(f"/api/v1/trials/{first}/run")
        wait_for_trial(client, first)
        yield app


def _fresh_token(app) -> str:
    # A token per case: DELETE /api/v1/tokens/{id} and POST /api/v1/auth/logout are fuzzed
    # too, and may revoke the token the previous case used. Nothing is excluded for that.
    with app.state.database.unit_of_work() as db:
        _t, token = accounts.create_api_token(db, EXPERIMENTER, name="case", actor="test")
    return token


KNOWN_IDS = {"experiment_id": 1, "subject_id": 1, "session_id": 1, "trial_id": 1}
CHECKS = [not_a_server_error, response_schema_conformance, content_type_conformance]


def test_api_never_fails_and_matches_its_schema(fuzz_app):
    # schemathesis' own pytest plugin (`from_fixture` + `parametrize`) breaks on pytest 9
    # (it sets `Function._nodeid`), so each operation gets its own hypothesis test here;
    # every operation of the schema is run, none excluded.
    schema = schemathesis.openapi.from_asgi("/openapi.json", fuzz_app)
    failures: dict[str, str] = {}
    statuses: dict[str, Counter] = {}
    labels = []
    for result in schema.get_all_operations():
        operation = result.ok()
        labels.append(operation.label)
        # half the cases aim at the rows that exist (random ids are nearly always 404s)
        names = {p.name for p in operation.path_parameters}
        known = {k: v for k, v in KNOWN_IDS.items() if k in names}
        for mode, n_examples, checks in (
            (GenerationMode.POSITIVE, 10, CHECKS),
            (GenerationMode.NEGATIVE, 5, [not_a_server_error]),
        ):
            strategy = operation.as_strategy(generation_mode=mode)
            if known:
                strategy = st.one_of(operation.as_strategy(generation_mode=mode, path_parameters=known), strategy)

            @given(case=strategy)
            @settings(
                max_examples=n_examples,
                deadline=None,
                derandomize=True,
                database=None,
                suppress_health_check=list(HealthCheck),
                phases=[Phase.explicit, Phase.generate],
            )
            def check_operation(case):
                response = case.call_and_validate(
                    headers={"Authorization": f"Bearer {_fresh_token(fuzz_app)}"}, checks=checks
                )
                if mode is GenerationMode.POSITIVE:
                    statuses.setdefault(operation.label, Counter())[response.status_code] += 1

            try:
                check_operation()
            except Unsatisfiable:
                # negative mode on an operation without parameters or body: no invalid input exists
                assert (
                    mode is GenerationMode.NEGATIVE and not list(operation.path_parameters) and not list(operation.body)
                )
            except (Exception, BaseExceptionGroup) as exc:  # noqa: BLE001 - collect every failure, report them all
                failures[f"{operation.label} ({mode.value})"] = f"{type(exc).__name__}: {str(exc)[:1500]}"
    n_operations = sum(len(ops) for ops in fuzz_app.openapi()["paths"].values())
    assert len(labels) == n_operations
    print("\n".join(f"{label}: {dict(c)}" for label, c in statuses.items()))
    # authenticated for real: most operations answered 2xx at least once
    succeeded = [label for label, c in statuses.items() if any(200 <= code < 300 for code in c)]
    assert len(succeeded) >= n_operations // 2, statuses
    assert not failures, "\n\n".join(f"{label}:\n{msg}" for label, msg in failures.items())
