"""Run one trial on a rig, what the server calls: in this process, or in a spawned one.

`run_trial` builds the rig (from a spec, with `make_rig`), opens it, runs a
`RealtimeLoop` and returns its `TrialRecording`. With ``in_process=False`` the loop runs
in a spawned process of its own (`TrialProcess`), so web traffic cannot delay a step,
and its `SampleChunk`s are streamed back over a queue. A spawned process spends a second
or more importing numpy and loading the compiled kernel before its first step;
`StandbyTrialProcess` keeps one such process started and warmed before its trial is
known, so a trial handed to it steps within tens of milliseconds.
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import queue as queue_mod
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Mapping
from typing import Any

from .lsl import LslOutlets
from .params import AssistParams, ConstantMass, ExponentialMass, MassLaw
from .realtime_loop import RealtimeLoop, SampleChunk, TrialRecording
from .rig import Rig, RigError
from .rig_factory import make_rig

__all__ = ["StandbyPool", "StandbyTrialProcess", "TrialProcess", "run_trial"]


def _build_rig(rig: Any, params: AssistParams, law: MassLaw) -> tuple[Rig, bool]:
    """(rig, made_here): a spec or a factory is built (and later closed) here."""
    if isinstance(rig, Mapping):
        return make_rig(rig, params, law), True
    if callable(rig) and not isinstance(rig, Rig):
        return rig(), True
    return rig, False


def _build_lsl(lsl: Any) -> tuple[Any, bool]:
    if lsl is None or lsl is False:
        return None, False
    if lsl is True or isinstance(lsl, Mapping):
        return LslOutlets(**(dict(lsl) if isinstance(lsl, Mapping) else {})), True
    return lsl, False


def _run_here(
    rig: Any,
    params: AssistParams,
    law: MassLaw,
    duration: float,
    *,
    paced: bool,
    on_samples: Callable | None,
    stop_event: Any,
    lsl: Any,
    trial_info: Mapping[str, Any] | None,
    **loop_options: Any,
) -> TrialRecording:
    rig_obj, made = _build_rig(rig, params, law)
    outlets, made_lsl = _build_lsl(lsl)
    try:
        rig_obj.open()
        loop = RealtimeLoop(
            rig_obj,
            params,
            law,
            duration,
            paced=paced,
            on_samples=on_samples,
            stop_event=stop_event,
            lsl=outlets,
            **loop_options,
        )
        rec = loop.run(trial_info)
    finally:
        if made:
            rig_obj.close()
        if made_lsl and outlets is not None:
            outlets.close()
    if isinstance(rig, Mapping):
        rec.provenance.setdefault("rig_spec", dict(rig))
    return rec


class _OrphanStop:
    """The trial process's stop: the server's abort, or the server itself gone.

    Once the parent is gone the shared event is never touched again (its lock may have
    died with the parent).
    """

    def __init__(self, stop_event: Any):
        self.stop_event = stop_event
        self.orphaned = False

    def is_set(self) -> bool:
        return self.orphaned or self.stop_event.is_set()


_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _arm_parent_watchdog(stop_event: Any, parent_pid: int | None) -> _OrphanStop:
    """At the trial process's start: stop the trial (command zero) the moment its parent dies.

    A server killed with SIGKILL runs no clean-up, and a daemon child is then adopted by
    init and would go on commanding the rig until the trial's end. On Linux the kernel
    sends the child SIGUSR1 when the parent dies (``prctl(PR_SET_PDEATHSIG)``; strictly,
    when the thread that started it ends, and the server's thread waits for the trial);
    elsewhere a thread watches the parent's pid. Either marks the stop set, which the loop
    checks every step, so it faults "aborted" and commands zero. A parent already gone by
    the time this runs is caught by comparing the parent pid.
    """
    guard = _OrphanStop(stop_event)

    def orphaned(*_: Any) -> None:
        guard.orphaned = True

    armed = False
    if sys.platform.startswith("linux"):
        try:
            signal.signal(signal.SIGUSR1, orphaned)
            libc = ctypes.CDLL(None, use_errno=True)
            armed = libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGUSR1), 0, 0, 0) == 0
        except (OSError, AttributeError, ValueError):
            armed = False
    if not armed:

        def watch() -> None:
            while not guard.orphaned:
                if parent_pid is not None and os.getppid() != parent_pid:
                    orphaned()
                time.sleep(0.05)

        threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()
    if parent_pid is not None and os.getppid() != parent_pid:
        orphaned()
    return guard


def _child_main(
    q: Any,
    stop_event: Any,
    rig: Any,
    params: AssistParams,
    law: MassLaw,
    duration: float,
    paced: bool,
    lsl: Any,
    trial_info: Any,
    loop_options: dict[str, Any],
    guard: _OrphanStop | None = None,
) -> None:
    # The step must not wait for the GIL behind the queue's feeder thread for long.
    sys.setswitchinterval(0.0002)
    if guard is None:
        parent = mp.parent_process()
        guard = _arm_parent_watchdog(stop_event, parent.pid if parent is not None else None)
    stop_event = guard
    try:
        rec = _run_here(
            rig,
            params,
            law,
            duration,
            paced=paced,
            on_samples=lambda c: q.put(("samples", c)),
            stop_event=stop_event,
            lsl=lsl,
            trial_info=trial_info,
            **loop_options,
        )
        if stop_event.orphaned:
            # Nobody reads the queue any more: exit without waiting for its feeder thread.
            q.cancel_join_thread()
            return
        q.put(("done", rec))
    except BaseException as exc:  # report everything; the parent raises it
        if stop_event.orphaned:
            q.cancel_join_thread()
            return
        q.put(("error", f"{type(exc).__name__}: {exc}", traceback.format_exc()))


# What a standby process runs before its trial: both mass laws' kernels, unpaced, briefly.
_WARM_SPEC = {"kind": "sim", "subject_seed": 1, "box": "medium"}
_WARM_LAWS = (ConstantMass(0.5), ExponentialMass(0.5, 6.0, 6.0))


def _standby_main(jobs: Any, q: Any, stop_event: Any) -> None:
    """A trial process started before its trial: warm up, say so, then run the trial it is given."""
    parent = mp.parent_process()
    guard = _arm_parent_watchdog(stop_event, parent.pid if parent is not None else None)
    try:
        for law in _WARM_LAWS:
            _run_here(
                _WARM_SPEC,
                AssistParams(),
                law,
                0.05,
                paced=False,
                on_samples=None,
                stop_event=None,
                lsl=None,
                trial_info=None,
            )
    except BaseException as exc:  # the trial would fail the same way: report it then
        q.put(("warm-failed", f"{type(exc).__name__}: {exc}"))
    else:
        q.put(("ready",))
    while True:
        if guard.is_set():
            q.cancel_join_thread()
            return
        try:
            job = jobs.get(timeout=0.1)
        except queue_mod.Empty:
            continue
        if job is None:  # released unused
            return
        _child_main(q, stop_event, *job, guard=guard)
        return


class TrialProcess:
    """One trial in a spawned process of its own, streaming chunks back.

    ``rig`` must be picklable: a spec dict for `make_rig` (or a module-level factory).
    Use `start`, then iterate `chunks` (or call `wait`), `abort` to stop early.

    Parameters
    ----------
    rig : dict or callable
        Picklable rig spec or module-level factory.
    params, law, duration, paced, lsl, trial_info, **loop_options
        As for `run_trial`.
    """

    def __init__(
        self,
        rig: Any,
        params: AssistParams,
        law: MassLaw,
        duration: float,
        *,
        paced: bool = True,
        lsl: Any = None,
        trial_info: Mapping[str, Any] | None = None,
        **loop_options: Any,
    ):
        ctx = mp.get_context("spawn")
        self._queue = ctx.Queue()
        self._stop = ctx.Event()
        self.duration = float(duration)
        self._jobs = None
        self._proc = ctx.Process(
            target=_child_main,
            name="assistlab-trial",
            daemon=True,
            args=(
                self._queue,
                self._stop,
                rig,
                params,
                law,
                duration,
                paced,
                lsl,
                dict(trial_info or {}),
                loop_options,
            ),
        )
        self.recording: TrialRecording | None = None

    def start(self) -> TrialProcess:
        """Spawn the process (imports numpy and the kernel: ~1 s).

        Returns
        -------
        TrialProcess
            self.
        """
        self._proc.start()
        return self

    def abort(self) -> None:
        """Ask the loop to fault the trial ("aborted") and command zero.

        Returns
        -------
        None
        """
        self._stop.set()

    def chunks(self, timeout: float | None = None, stop_event: Any = None) -> Iterator[SampleChunk]:
        """Yield chunks as they arrive until the trial ends (then `recording` is set).

        Raises
        ------
        RigError
            If the process reports an error, dies, or nothing arrives for too long.

        Parameters
        ----------
        timeout : float, optional
            Give up after this long, s (default 2 × duration + 120).
        stop_event : object with ``is_set()``, optional
            Checked while waiting; when set the trial is aborted.

        Returns
        -------
        iterator of SampleChunk
            The chunks, in order.
        """
        limit = timeout if timeout is not None else 2 * self.duration + 120.0
        deadline = time.monotonic() + limit
        while True:
            if stop_event is not None and stop_event.is_set():
                self.abort()
            try:
                msg = self._queue.get(timeout=0.1)
            except queue_mod.Empty:
                if not self._proc.is_alive() and self._queue.empty():
                    raise RigError(f"trial process died (exit code {self._proc.exitcode})") from None
                if time.monotonic() > deadline:
                    self.abort()
                    raise RigError(f"trial process gave no result within {limit:.0f} s") from None
                continue
            kind = msg[0]
            if kind in ("ready", "warm-failed"):  # a standby's word on its warm-up
                continue
            if kind == "samples":
                yield msg[1]
            elif kind == "done":
                self.recording = msg[1]
                return
            else:
                # The reason is one line (it is stored as the trial's fault reason); the
                # child's traceback goes with the exception, for the log.
                err = RigError(f"trial process failed: {msg[1]}")
                err.remote_traceback = msg[2]
                raise err

    def wait(
        self,
        on_samples: Callable[[SampleChunk], None] | None = None,
        stop_event: Any = None,
        timeout: float | None = None,
    ) -> TrialRecording:
        """Drain the chunks (passing each to on_samples) and return the recording.

        Parameters
        ----------
        on_samples : callable, optional
            Called with each chunk, in this thread.
        stop_event : object with ``is_set()``, optional
            Aborts the trial when set.
        timeout : float, optional
            As for `chunks`.

        Returns
        -------
        TrialRecording
            The trial.
        """
        try:
            for c in self.chunks(timeout=timeout, stop_event=stop_event):
                if on_samples is not None:
                    on_samples(c)
        finally:
            self.close()
        assert self.recording is not None
        return self.recording

    def close(self) -> None:
        """Join the process (terminating it if it does not end by itself).

        Returns
        -------
        None
        """
        self._proc.join(timeout=5.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=2.0)


class StandbyTrialProcess(TrialProcess):
    """A `TrialProcess` spawned and warmed up before its trial is known.

    Start it ahead of time (`start`); `ready` turns true once it has imported numpy,
    loaded both mass laws' kernels and waits. `assign` hands it its trial (then use it as
    a `TrialProcess`); `release` lets an unused one go. Each runs one trial: take a new
    one for the next.
    """

    def __init__(self) -> None:
        ctx = mp.get_context("spawn")
        self._queue = ctx.Queue()
        self._stop = ctx.Event()
        self._jobs = ctx.Queue()
        self._ready = False
        self.duration = 0.0
        self.recording = None
        self._proc = ctx.Process(
            target=_standby_main,
            name="assistlab-trial-standby",
            daemon=True,
            args=(self._jobs, self._queue, self._stop),
        )

    @property
    def ready(self) -> bool:
        """True once the process has warmed up and waits for its trial (never blocks)."""
        if not self._ready:
            try:
                # Only its word on the warm-up comes before a trial is assigned.
                self._ready = self._queue.get_nowait()[0] == "ready"
            except queue_mod.Empty:
                pass
        return self._ready and self._proc.is_alive()

    def assign(
        self,
        rig: Any,
        params: AssistParams,
        law: MassLaw,
        duration: float,
        *,
        paced: bool = True,
        lsl: Any = None,
        trial_info: Mapping[str, Any] | None = None,
        **loop_options: Any,
    ) -> StandbyTrialProcess:
        """Give the process its trial; it starts at once if warm.

        Parameters
        ----------
        rig, params, law, duration, paced, lsl, trial_info, **loop_options
            As for `TrialProcess`.

        Returns
        -------
        StandbyTrialProcess
            self.
        """
        self.duration = float(duration)
        self._jobs.put((rig, params, law, duration, paced, lsl, dict(trial_info or {}), loop_options))
        return self

    def release(self) -> None:
        """Let an unused standby process end.

        Returns
        -------
        None
        """
        if self._proc.is_alive():
            self._jobs.put(None)
        self.close()


class StandbyPool:
    """One `StandbyTrialProcess` kept started for the next trial of a server process.

    `take` hands over the standby (warm, or still warming: either beats a cold spawn) or
    None once closed; `refill` starts the next one. The server refills after a trial has
    ended, so the warm-up never competes with a running trial for the CPU.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._next: StandbyTrialProcess | None = None
        self._closed = False

    def refill(self) -> None:
        """Start a standby process unless one is waiting (or the pool is closed).

        Returns
        -------
        None
        """
        with self._lock:
            if self._closed or (self._next is not None and self._next._proc.is_alive()):
                return
            self._next = StandbyTrialProcess().start()

    def take(self) -> StandbyTrialProcess | None:
        """The waiting standby process, now the caller's.

        Returns
        -------
        StandbyTrialProcess or None
            None if none waits (or it died).
        """
        with self._lock:
            proc, self._next = self._next, None
        if proc is not None and not proc._proc.is_alive():
            proc.close()
            return None
        return proc

    @property
    def ready(self) -> bool:
        """True while a warmed-up process waits."""
        with self._lock:
            return self._next is not None and self._next.ready

    def close(self) -> None:
        """Let the waiting process go; `refill` does nothing from now on.

        Returns
        -------
        None
        """
        with self._lock:
            self._closed = True
            proc, self._next = self._next, None
        if proc is not None:
            proc.release()


def run_trial(
    rig: Any,
    params: AssistParams,
    law: MassLaw,
    duration: float,
    *,
    paced: bool = True,
    on_samples: Callable[[SampleChunk], None] | None = None,
    in_process: bool = True,
    stop_event: Any = None,
    lsl: Any = None,
    trial_info: Mapping[str, Any] | None = None,
    standby: StandbyTrialProcess | None = None,
    **loop_options: Any,
) -> TrialRecording:
    """Run one trial on a rig; what the server calls.

    Parameters
    ----------
    rig : dict, Rig or callable
        A spec for `make_rig` (``{"kind": "sim", "subject_seed": 3, "box": "medium"}``,
        ``{"kind": "udp", "host": ..., "port": ..., "profile": {...}}``), a rig object
        (in-process only; opened but not closed here) or a zero-argument factory.
    params, law, duration
        As for `simulate`.
    paced : bool
        Real time (True) or as fast as possible.
    on_samples : callable, optional
        Receives each `SampleChunk` (``chunk_size`` samples, default 50). With
        ``in_process=False`` it runs in the caller's process and thread, never in the
        loop's.
    in_process : bool
        False: run the loop in a spawned process of its own (a picklable ``rig`` spec)
        and stream the chunks back; this call blocks until the trial ends.
    stop_event : object with ``is_set()``, optional
        Set it to abort the trial (it faults with reason "aborted", command zero).
    lsl : bool, dict or LslOutlets, optional
        True or ``{"name": ..., "source_id": ...}``: push to LSL outlets made for the
        trial (in the loop's process).
    trial_info : dict, optional
        Passed to ``rig.start_trial`` and into the LSL start marker.
    standby : StandbyTrialProcess, optional
        With ``in_process=False``: run the trial in this process, started (and warmed up)
        beforehand, instead of spawning one now.
    **loop_options
        `RealtimeLoop` keywords: ``max_consecutive_misses``, ``spin_us``,
        ``chunk_size``, ``realtime_priority``.

    Returns
    -------
    TrialRecording
    """
    if in_process:
        return _run_here(
            rig,
            params,
            law,
            duration,
            paced=paced,
            on_samples=on_samples,
            stop_event=stop_event,
            lsl=lsl,
            trial_info=trial_info,
            **loop_options,
        )
    if not (isinstance(rig, Mapping) or callable(rig)) or isinstance(rig, Rig):
        raise ValueError("rig: a spec dict (or a module-level factory) is needed to run the trial in its own process")
    if standby is not None:
        proc: TrialProcess = standby.assign(
            rig, params, law, duration, paced=paced, lsl=lsl, trial_info=trial_info, **loop_options
        )
    else:
        proc = TrialProcess(
            rig, params, law, duration, paced=paced, lsl=lsl, trial_info=trial_info, **loop_options
        ).start()
    rec = proc.wait(on_samples=on_samples, stop_event=stop_event)
    if isinstance(rig, Mapping):
        rec.provenance.setdefault("rig_spec", dict(rig))
    return rec
