"""The same power result in this process, on one Dask worker and on two worker processes."""

from __future__ import annotations

import pytest
from distributed import Client, LocalCluster

from app.power.cluster import run_power
from app.power.engine import ProtocolSimulator
from tests.power.helpers import law_protocol

pytestmark = pytest.mark.nodb


def test_identical_in_process_on_one_worker_and_on_two_processes():
    sim = ProtocolSimulator(law_protocol())
    kwargs = dict(sizes=[3, 5], studies=30, seed=2026, alpha=0.05)
    here = run_power(sim, **kwargs).as_json()
    for workers in (1, 2):
        with (
            LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None) as cluster,
            Client(cluster) as client,
        ):
            seen = []
            there = run_power(sim, client=client, progress=lambda d, t: seen.append((d, t)), **kwargs).as_json()
            assert len(client.scheduler_info()["workers"]) == workers
        assert there == here, f"{workers} worker(s) gave another result"
        assert seen[-1] == (30, 30) and len(seen) == 3  # three tasks of 10 studies
