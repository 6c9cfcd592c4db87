"""Where the simulated studies run: in this process, an embedded Dask cluster, or an existing one.

The studies are cut into tasks of ``CHUNK_STUDIES`` (a fixed size, so the sums over
studies do not depend on how many workers shared them); each task's tally comes back to
this process and the tallies are added in task order. A study's seed depends only on
the experiment's seed and its index, so in-process, one worker and many workers give the
same result.
"""

from __future__ import annotations

import contextlib
import os
import uuid
from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING

from app.power.engine import (
    PowerResult,
    StudySimulator,
    StudyTally,
    chunk_bounds,
    power_result,
    run_in_process,
    simulate_studies,
)

if TYPE_CHECKING:
    from distributed import Client

__all__ = ["PowerCancelled", "run_power", "dask_client", "SCHEDULER_ENV"]

#: An existing Dask scheduler's address (``tcp://host:8786``); unset: an embedded cluster.
SCHEDULER_ENV = "ASSISTLAB_DASK_SCHEDULER"


class PowerCancelled(Exception):
    """The caller asked to stop; the studies done so far are discarded."""


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, *, workers: int | None = None) -> Iterator[Client]:
    """A client of the scheduler at ``scheduler`` or, without one, of an embedded local cluster.

    The embedded cluster has ``workers`` processes (default: this machine's cores), one
    thread each: a task's simulation runs on one core, so processes scale it without
    sharing the GIL.
    """
    # distributed takes most of a second to import: only a run on Dask pays it, not every server start
    from distributed import Client, LocalCluster  # noqa: PLC0415

    if scheduler:
        with Client(scheduler, timeout="10s") as client:
            yield client
        return
    n = workers or os.cpu_count() or 1
    with (
        LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            worker_dashboard_address=None,
            silence_logs=40,
        ) as cluster,
        Client(cluster) as client,
    ):
        yield client


def run_power(
    simulator: StudySimulator,
    *,
    sizes: Sequence[int],
    studies: int,
    seed: int,
    alpha: float,
    client: Client | None = None,
    progress: Callable[[int, int], None] | None = None,
    cancelled: Callable[[], bool] | None = None,
) -> PowerResult:
    """Run ``studies`` simulated studies at each of ``sizes`` and count the significant tests.

    ``client``: a Dask client (`dask_client`); None runs them here, task by task.
    ``progress(done, total)`` is called as tasks finish; ``cancelled()`` is polled then,
    and True cancels the remaining tasks and raises `PowerCancelled`.
    """
    sizes = list(sizes)
    if client is None:

        def step(done: int, total: int) -> None:
            if progress is not None:
                progress(done, total)
            if cancelled is not None and cancelled():
                raise PowerCancelled()

        return run_in_process(simulator, sizes=sizes, studies=studies, seed=seed, alpha=alpha, progress=step)
    bounds = chunk_bounds(studies)
    # a worker process runs one simulation thread: the cluster's processes are the parallelism
    single = getattr(simulator, "single_threaded", None)
    if single is not None:
        simulator = single()
    from distributed import as_completed  # noqa: PLC0415  (imported with the client: dask_client)

    run = uuid.uuid4().hex[:12]
    # one copy of the simulator on the cluster instead of one per task
    [remote] = client.scatter([simulator], broadcast=True, hash=False)
    futures = [
        client.submit(simulate_studies, remote, seed, sizes, alpha, a, b, pure=False, key=f"power-{run}-{a}")
        for a, b in bounds
    ]
    order = {f.key: i for i, f in enumerate(futures)}
    tallies: list[StudyTally | None] = [None] * len(futures)
    done = 0
    try:
        for future in as_completed(futures):
            tally = future.result()
            tallies[order[future.key]] = tally
            done += tally.studies
            if progress is not None:
                progress(done, studies)
            if cancelled is not None and cancelled():
                raise PowerCancelled()
    except BaseException:
        client.cancel(futures)
        raise
    total = StudyTally.zeros(len(simulator.tests), len(sizes))
    for tally in tallies:
        assert tally is not None
        total.add(tally)
    return power_result(simulator, sizes, total, seed=seed, alpha=alpha)
