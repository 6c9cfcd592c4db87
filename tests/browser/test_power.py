"""The power page in Chromium against the real server: start, progress, result, cancel."""

from __future__ import annotations

import pytest

from app.accounts import service as accounts
from app.db import Database
from app.experiments import service as experiments
from app.experiments.schemas import ExperimentCreate
from app.power.engine import ProtocolSimulator
from tests.browser.conftest import PASSWORD
from tests.browser.test_dashboard import VIEWPORT, Watch, login
from tests.power.helpers import law_protocol
from tests.support.server import LiveServer


@pytest.fixture
def power_server(database_url, tmp_path):
    """The real server; its power jobs run in the server process (no Dask processes to start)."""
    data_dir = tmp_path / "data"
    data_dir.mkdir()
    db = Database(database_url)
    with db.unit_of_work() as s:
        user = accounts.create_user(s, "experimenter", PASSWORD, "experimenter", actor="test")
        body = ExperimentCreate(name="Plan", protocol=law_protocol().model_dump(mode="json"))
        experiment_id = experiments.create_experiment(s, body, actor="test", owner_id=user.id).id
    db.dispose()
    server = LiveServer(database_url=database_url, data_dir=data_dir, extra_env={"ASSISTLAB_POWER_WORKERS": "0"})
    server.start(timeout=300)  # a busy machine starts a worker slowly
    yield server, experiment_id
    server.kill()


def test_plan_power_start_progress_result_and_cancel(power_server, new_context, shot):
    server, experiment_id = power_server
    context = new_context(viewport=VIEWPORT)
    page = context.new_page()
    watch = Watch(page)
    login(page, server)
    page.goto(f"{server.url}/experiments/{experiment_id}")
    page.click("#power-link")
    page.wait_for_url(f"{server.url}/experiments/{experiment_id}/power")
    assert page.locator("#power-none").is_visible()

    page.fill("#power-subjects", "3, 6")
    page.fill("#power-studies", "0")
    page.click("#start-power")
    assert page.locator("#error-studies").inner_text() == "studies must be >= 1"

    page.fill("#power-studies", "120")
    page.fill("#power-seed", "7")
    page.click("#start-power")
    page.wait_for_selector("#power-bar")
    assert page.locator("#power-status").inner_text() == "running"
    assert page.locator("#power-done").inner_text().endswith("/ 120 studies")
    # htmx polls the progress: studies done climb, and a time left appears once the first are done
    page.wait_for_function(
        "() => { const b = document.querySelector('#power-bar'); return b && b.value > 0 && b.value < 120; }",
        timeout=300_000,
    )
    page.wait_for_function(
        "() => { const l = document.querySelector('#power-left'); return l && /s left/.test(l.textContent); }",
        timeout=300_000,
    )
    shot(page, "progress")
    page.wait_for_selector("#power-status:text('complete')", timeout=600_000)
    assert page.locator("#power-table tbody tr").count() == len(ProtocolSimulator(law_protocol()).tests)
    headers = page.locator("#power-table thead th").all_text_contents()
    assert headers == ["Test", "N = 3", "N = 6"]
    # one chart per measure and kind of test, each with the 0.8 line: the ANOVAs of the three
    # motion measures, the perceived weight's, and the paired comparisons of the three measures
    charts = page.locator("#power-curves svg.power-chart")
    assert charts.count() == 7
    assert page.locator("#power-curves line.target").count() == 7
    assert "power 0.8" in page.locator("#power-curves").inner_text()
    shot(page, "result")

    page.fill("#power-subjects", "30")
    page.fill("#power-studies", "20000")
    page.click("#start-power")
    page.wait_for_selector("#power-bar")
    page.click("#cancel-power")
    page.wait_for_selector("#power-status:text('cancelled')", timeout=300_000)
    assert "Cancelled after" in page.locator("#power-error").inner_text()
    shot(page, "cancelled")
    assert not watch.csp, watch.csp
    assert not watch.errors, watch.errors
