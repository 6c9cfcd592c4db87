"""A real `assistlab serve` subprocess on a free loopback port, for browser and crash tests."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class LiveServer:
    """A running `assistlab serve`; ``restart()`` kills it (SIGKILL) and starts it again."""

    database_url: str
    data_dir: Path
    workers: int = 1
    port: int = field(default_factory=_free_port)
    proc: subprocess.Popen | None = None
    log_path: Path | None = None
    extra_env: dict[str, str] = field(default_factory=dict)
    log_level: str = "warning"

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def env(self) -> dict[str, str]:
        env = dict(os.environ)
        # Each start imports the whole app (numpy, scipy, dask, FastAPI): compiled from
        # source every time where PYTHONDONTWRITEBYTECODE is set, 14 CPU-seconds on the CI
        # machine, 5.6 with cached bytecode. A test that restarts the server (the crash
        # test: five times within its deadline) must not spend its time there.
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        env.update(
            ASSISTLAB_DATABASE_URL=self.database_url,
            ASSISTLAB_DATA_DIR=str(self.data_dir),
            ASSISTLAB_ENVIRONMENT="test",
            ASSISTLAB_SECRET_KEY="browser-test-secret-" + "k" * 40,
        )
        env.update(self.extra_env)
        return env

    def start(self, timeout: float = 180.0) -> None:  # a loaded 2-core machine takes a minute
        self.log_path = self.data_dir / f"server-{self.port}.log"
        log = open(self.log_path, "ab")
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "app.cli",
                "serve",
                "--host",
                "127.0.0.1",
                "--port",
                str(self.port),
                "--workers",
                str(self.workers),
                "--log-level",
                self.log_level,
            ],
            env=self.env(),
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited: {self.log_path.read_text()[-2000:]}")
            try:
                with urllib.request.urlopen(self.url + "/healthz", timeout=1) as r:
                    if r.status == 200:
                        return
            except OSError:
                time.sleep(0.1)
        self.kill()  # not left running behind the failed test
        raise RuntimeError("server did not start in time")

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=10)
        self.proc = None

    def restart(self) -> None:
        self.kill()
        self.start()
