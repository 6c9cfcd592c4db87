"""The staircase preset's power page in Chromium: the PSE and JND tests get their charts and rows."""

from __future__ import annotations

import pytest

from app.accounts import service as accounts
from app.db import Database
from app.experiments import service as experiments
from app.experiments.schemas import ExperimentCreate
from app.power.engine import ProtocolSimulator
from app.protocols import get_preset
from tests.browser.conftest import PASSWORD
from tests.browser.test_dashboard import VIEWPORT, Watch, login
from tests.support.server import LiveServer


@pytest.fixture
def staircase_server(database_url, tmp_path):
    data_dir = tmp_path / "data"
    data_dir.mkdir()
    db = Database(database_url)
    with db.unit_of_work() as s:
        user = accounts.create_user(s, "experimenter", PASSWORD, "experimenter", actor="test")
        body = ExperimentCreate(name="JND plan", preset="weight-jnd-staircase")
        experiment_id = experiments.create_experiment(s, body, actor="test", owner_id=user.id).id
    db.dispose()
    server = LiveServer(database_url=database_url, data_dir=data_dir, extra_env={"ASSISTLAB_POWER_WORKERS": "0"})
    server.start(timeout=300)
    yield server, experiment_id
    server.kill()


def test_the_staircase_presets_power_shows_pse_and_jnd(staircase_server, new_context, shot):
    server, experiment_id = staircase_server
    context = new_context(viewport=VIEWPORT)
    page = context.new_page()
    watch = Watch(page)
    login(page, server)
    page.goto(f"{server.url}/experiments/{experiment_id}/power")
    page.fill("#power-subjects", "4, 8")
    page.fill("#power-studies", "10")
    page.fill("#power-seed", "3")
    page.click("#start-power")
    page.wait_for_selector("#power-status:text('complete')", timeout=600_000)
    assert page.locator("#power-table tbody tr").count() == len(
        ProtocolSimulator(get_preset("weight-jnd-staircase")).tests
    )
    titles = page.locator("#power-curves svg.power-chart title").all_text_contents()
    assert "PSE (kg): power against the number of subjects" in titles
    assert "JND (kg): power against the number of subjects" in titles
    assert "PSE (kg): m1_kg × size (repeated measures) — m1_kg" in page.locator("#power-table").inner_text()
    shot(page, "staircase-result")
    assert not watch.csp, watch.csp
    assert not watch.errors, watch.errors
