"""Browser-test harness: the real server (uvicorn subprocess on a free loopback port, fresh
database) and Debian's Chromium driven by Playwright. Screenshots go to test-artifacts/."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from tests.support.server import LiveServer

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
ARTIFACTS = Path(__file__).resolve().parents[2] / "test-artifacts" / "browser"
PASSWORD = "experimenter-password"


@pytest.fixture
def live_server(database_url, tmp_path):
    """The real server on a fresh database, with an experimenter account (``experimenter`` /
    ``PASSWORD``)."""
    from app.accounts import service
    from app.db import Database

    data_dir = tmp_path / "data"
    data_dir.mkdir()
    db = Database(database_url)
    with db.unit_of_work() as s:
        service.create_user(s, "experimenter", PASSWORD, "experimenter", actor="test")
    db.dispose()
    server = LiveServer(database_url=database_url, data_dir=data_dir)
    server.start()
    yield server
    server.kill()


@pytest.fixture(scope="session")
def browser():
    if not Path(CHROMIUM).exists():
        # Never a silent skip: a run that cannot drive the browser says so and fails.
        pytest.fail(
            f"{CHROMIUM} is missing: install Debian's chromium (`make test` does when it runs as root; "
            "`apt-get install chromium`), or leave the browser tests out with `-m 'not browser'`"
        )
    from playwright.sync_api import sync_playwright

    pw = sync_playwright().start()
    b = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
    yield b
    b.close()
    pw.stop()


@pytest.fixture
def new_context(browser):
    """Factory of isolated browser contexts (an experimenter PC, a tablet, ...)."""
    contexts = []

    def make(**kwargs):
        ctx = browser.new_context(**kwargs)
        contexts.append(ctx)
        return ctx

    yield make
    for ctx in contexts:
        ctx.close()


@pytest.fixture
def shot(request):
    """``shot(page, "step")`` saves test-artifacts/browser/<test>/<n>-<step>.png."""
    folder = ARTIFACTS / request.node.name
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True, exist_ok=True)
    counter = iter(range(1, 1000))

    def take(page, step: str) -> Path:
        path = folder / f"{next(counter):02d}-{step}.png"
        # caret="initial": Playwright's default hides the caret by leaving style="" on the
        # page's inputs, which htmx's settle then copies onto the swapped-in input: a
        # CSP violation (style-src 'self') the page itself never causes
        page.screenshot(path=str(path), full_page=True, caret="initial")
        return path

    return take
