"""Adapt a stored trial to sim_backend: parameters, mass law, operator, and run it on a Rig.

Every run — the instant simulation or a real rig — goes through sim_backend's
``RealtimeLoop`` behind the one ``Rig`` interface; only the rig spec differs.
"""

from __future__ import annotations

import platform
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

import sim_backend
from app import __version__
from app.protocols import AdaptiveStimulus, Protocol, derive_trial_seed, get_preset, rendered_lifts
from sim_backend import AssistParams, Box, ConstantMass, ExponentialMass, trial_metrics
from sim_backend.trial_runner import StandbyTrialProcess, run_trial

SIGNAL_NAMES = ("t", "force", "xd", "vd", "x", "v", "vc", "m1", "a")
# zlib over the float32 samples, signal-major: 9 rows of n values in SIGNAL_NAMES order.
SIGNALS_ENCODING = "f32-zlib-v1:" + ",".join(SIGNAL_NAMES)


def assist_params(protocol: Protocol, condition: dict[str, Any]) -> AssistParams:
    return AssistParams(m2=float(condition["m2_kg"]), **protocol.rig.overrides())


def mass_law(condition: dict[str, Any]):
    mass = condition["mass"]
    if mass["kind"] == "constant":
        return ConstantMass(m1=float(mass["m1"]))
    return ExponentialMass(
        final=float(mass["final"]),
        amplitude=float(mass["amplitude"]),
        rate=float(mass["rate"]),
        threshold=float(mass["threshold"]),
    )


def box(condition: dict[str, Any]) -> Box:
    b = condition["box"]
    return Box(b["name"], float(b["length_cm"]), float(b["width_cm"]), float(b["height_cm"]))


def operator_seed(session_seed: int) -> int:
    """Seed of the virtual operator who pushes the simulated rig for this session's subject."""
    return derive_trial_seed(session_seed, -1) % (2**31)


# Consecutive missed 1 ms deadlines the paced simulation tolerates (a whole second).
SIM_PACED_MAX_MISSES = 1000


@dataclass(frozen=True)
class RigConfig:
    """Where trials run (``Settings.rig``): ``sim`` instant, ``sim-paced`` real time in a
    process of its own, ``udp`` a real rig's bridge at ``host:port``."""

    mode: str = "sim"
    host: str = "127.0.0.1"
    port: int = 5005

    @classmethod
    def from_settings(cls, settings: Any) -> RigConfig:
        return cls(mode=settings.rig, host=settings.rig_host, port=settings.rig_port)

    @property
    def paced(self) -> bool:
        return self.mode != "sim"


def rig_spec(
    session_seed: int,
    condition: dict[str, Any],
    *,
    config: RigConfig | None = None,
    rig_profile: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The picklable description of the rig for one trial.

    The simulation is pushed by the session's virtual operator; a real rig by the
    person at it, through the experiment's calibration profile.
    """
    config = config or RigConfig()
    if config.mode == "udp":
        return {"kind": "udp", "host": config.host, "port": config.port, "profile": rig_profile or {}}
    return {"kind": "sim", "subject_seed": operator_seed(session_seed), "box": box(condition)}


def _jsonable_spec(spec: dict[str, Any]) -> dict[str, Any]:
    out = dict(spec)
    if isinstance(out.get("box"), Box):
        b = out["box"]
        out["box"] = {"name": b.name, "length_cm": b.length_cm, "width_cm": b.width_cm, "height_cm": b.height_cm}
    return out


def encode_signals(result) -> bytes:
    stacked = np.vstack([np.asarray(getattr(result, name), dtype=np.float32) for name in SIGNAL_NAMES])
    return zlib.compress(np.ascontiguousarray(stacked).tobytes(), level=6)


def decode_signals(blob: bytes, encoding: str) -> dict[str, np.ndarray]:
    """The stored samples back as float32 arrays by name."""
    if not encoding.startswith("f32-zlib-v1:"):
        raise ValueError(f"unknown signal encoding {encoding!r}")
    names = encoding.split(":", 1)[1].split(",")
    flat = np.frombuffer(zlib.decompress(blob), dtype=np.float32)
    rows = flat.reshape(len(names), -1)
    return {name: rows[i] for i, name in enumerate(names)}


@dataclass
class RunOutcome:
    metrics: dict[str, float] | None
    signals: bytes | None
    n_samples: int | None
    provenance: dict[str, Any]
    fault: str | None


def execute(
    protocol: Protocol,
    condition: dict[str, Any],
    session_seed: int,
    *,
    rig_profile: dict[str, Any] | None = None,
    config: RigConfig | None = None,
    on_samples: Callable[[Any], None] | None = None,
    standby: StandbyTrialProcess | None = None,
) -> RunOutcome:
    """Run one trial on the rig and summarise it. Never raises for a rig fault.

    ``rig_profile`` (the experiment's calibration) is recorded in the provenance and
    calibrates a real rig; the simulated rig works in SI units and does not apply it.
    A paced run (``sim-paced``, ``udp``) runs in a process of its own, so web traffic in
    this one cannot delay a step; ``on_samples`` then receives its `SampleChunk` s here,
    and ``standby`` (a process started and warmed before Run) saves that process's start.
    """

    config = config or RigConfig()
    params = assist_params(protocol, condition)
    law = mass_law(condition)
    spec = rig_spec(session_seed, condition, config=config, rig_profile=rig_profile)
    provenance = {
        "software": {
            "assistlab": __version__,
            "sim_backend": getattr(sim_backend, "__version__", __version__),
            "numpy": np.__version__,
            "python": platform.python_version(),
        },
        "rig": _jsonable_spec(spec),
        "model": {"params": params.to_dict(), "mass_law": law.to_dict()},
        "duration_s": protocol.trial_duration_s,
        "rig_profile": rig_profile,
    }
    provenance["rig_mode"] = config.mode
    if config.paced:
        provenance["trial_process"] = "warm standby" if standby is not None else "spawned at run"
    if not config.paced and standby is not None:
        standby.release()  # only a paced run uses a process of its own
        standby = None
    if config.paced:
        # A real rig faults after the loop's default run of missed deadlines (safety); the
        # simulation loses nothing by a late step, so a busy PC only slows its trace down.
        misses = {} if config.mode == "udp" else {"max_consecutive_misses": SIM_PACED_MAX_MISSES}
        recording = run_trial(
            spec,
            params,
            law,
            protocol.trial_duration_s,
            paced=True,
            in_process=False,
            on_samples=on_samples,
            chunk_size=100,
            standby=standby,
            **misses,
        )
    else:
        recording = run_trial(spec, params, law, protocol.trial_duration_s, paced=False)
    result = recording.result
    fault = None
    if result.fault is not None:
        fault = f"{result.fault.reason} at t = {result.fault.time:.3f} s"
    if len(result) < 2:
        return RunOutcome(None, None, len(result), provenance, fault or "no samples recorded")
    # Numbers only: a faulted run's summary also carries its reason (a string) and flags.
    metrics = {
        k: (float(v) if np.isfinite(v) else None)
        for k, v in trial_metrics(result).as_dict().items()
        if isinstance(v, (int, float, np.floating)) and not isinstance(v, bool)
    }
    provenance["timing"] = recording.timing.to_dict()
    provenance["link"] = recording.link
    return RunOutcome(metrics, encode_signals(result), len(result), provenance, fault)


def lift_condition(condition: dict[str, Any], mass: Any) -> dict[str, Any]:
    """The trial's condition with another mass set (a rendered comparison's lift)."""
    law = mass.model_dump(mode="json")
    return {**condition, "mass": law, "m2_kg": float(law["m2"])}


def effective_condition(condition: dict[str, Any], stimulus: dict[str, Any] | None) -> dict[str, Any]:
    """The condition the rig runs: an optimize trial's masses are its stimulus' (the setting
    the search proposed, or an arm of the confirmation block), not the placeholder of its
    pseudo-condition; any other trial runs its condition."""
    if not stimulus or stimulus.get("kind") != "optimize":
        return condition
    mass = dict(stimulus["masses"])
    mass.setdefault("kind", "constant")
    out = {**condition, "mass": mass, "m2_kg": float(mass["m2"]), "mass_law": mass["kind"]}
    out["m1_kg"] = float(mass["m1"] if mass["kind"] == "constant" else mass["final"])
    return out


def execute_rendered(
    protocol: Protocol,
    condition: dict[str, Any],
    stimulus: dict[str, Any],
    session_seed: int,
    *,
    rig_profile: dict[str, Any] | None = None,
    config: RigConfig | None = None,
    on_samples: Callable[[Any], None] | None = None,
) -> RunOutcome:
    """A rendered-comparison trial: two lifts of the box, in the order of `rendered_lifts`.

    Each lift is one `execute` run of ``trial_duration_s``. The trial keeps the standard
    lift's metrics (the condition's masses, comparable with every other trial of the
    condition); the signal holds both lifts one after the other (the second's time runs
    on from the first's end); ``provenance["lifts"]`` has each lift's role, mass set,
    metrics and sample count. A fault in either lift faults the trial (the second lift
    is not run after a faulted first).
    """
    s = AdaptiveStimulus.from_dict(stimulus)
    masses = rendered_lifts(protocol, s)
    roles = ("comparison", "standard") if s.interval == 1 else ("standard", "comparison")
    outcomes: list[RunOutcome] = []
    for mass in masses:
        outcome = execute(
            protocol,
            lift_condition(condition, mass),
            session_seed,
            rig_profile=rig_profile,
            config=config,
            on_samples=on_samples,
        )
        outcomes.append(outcome)
        if outcome.fault is not None or outcome.signals is None:
            break
    provenance = dict(outcomes[0].provenance)
    provenance["lifts"] = [
        {
            "lift": i + 1,
            "role": roles[i],
            "mass": masses[i].model_dump(mode="json"),
            "metrics": o.metrics,
            "n_samples": o.n_samples,
            "fault": o.fault,
            "model": o.provenance.get("model"),
        }
        for i, o in enumerate(outcomes)
    ]
    fault = next((f"lift {i + 1}: {o.fault}" for i, o in enumerate(outcomes) if o.fault is not None), None)
    if fault is not None or len(outcomes) < 2:
        last = outcomes[-1]
        return RunOutcome(None, None, last.n_samples, provenance, fault or "the second lift did not run")
    first, second = (decode_signals(o.signals, SIGNALS_ENCODING) for o in outcomes)  # type: ignore[arg-type]
    t0 = float(first["t"][-1]) + (float(first["t"][-1] - first["t"][-2]) if len(first["t"]) > 1 else 0.0)
    joined = np.vstack(
        [np.concatenate([first[n], second[n] + (t0 if n == "t" else 0.0)]) for n in SIGNAL_NAMES]
    ).astype(np.float32)
    standard = outcomes[roles.index("standard")]
    signals = zlib.compress(np.ascontiguousarray(joined).tobytes(), level=6)
    return RunOutcome(standard.metrics, signals, joined.shape[1], provenance, None)


def warm_up() -> float:
    """Load the compiled simulation kernels into this process; returns the seconds it took.

    The first trial a process simulates loads numba's cached machine code (about 0.8 s
    here) while holding the GIL, and every request of that worker waits meanwhile,
    including a write holding the SQLite lock that the other workers then queue on. The
    server calls this once per worker before it accepts requests.
    """

    t0 = time.perf_counter()
    for preset in ("rahman2011-exp1", "rahman2011-exp2"):  # constant and exponential mass laws
        protocol = get_preset(preset).model_copy(update={"trial_duration_s": 0.05})
        execute(protocol, protocol.conditions()[0].to_dict(), 1, config=RigConfig(mode="sim"))
    return time.perf_counter() - t0
