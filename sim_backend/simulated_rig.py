"""An in-process rig: the simulated servo plant driven by a virtual subject or a force trace.

Driven unpaced by `RealtimeLoop` it gives the samples of `simulate` (same force calls,
same plant steps, same order); paced, it stands in for the hardware at 1 kHz.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from .controller import ServoPlant
from .params import AssistParams
from .sources import ForceTrace
from .subjects import VirtualSubject

__all__ = ["SimulatedRig", "source_force"]


def source_force(source: Any, k: int, t: float, x: float, v: float) -> float:
    """The operator's force at step k from a `VirtualSubject` or a `ForceTrace`.

    Called exactly once per step (a subject may keep state between samples).

    Parameters
    ----------
    source : VirtualSubject or ForceTrace
        The operator.
    k : int
        Step index.
    t, x, v : float
        Sample time (s), slider position (m) and velocity (m/s).

    Returns
    -------
    float
        Force, N.
    """
    force = getattr(source, "force", None)
    if callable(force):
        return float(force(t, x, v))
    samples = getattr(source, "samples", source)
    return float(samples[k]) if k < len(samples) else 0.0


class SimulatedRig:
    """`Rig` made of a `ServoPlant` and a force source, in SI units (no calibration).

    Parameters
    ----------
    source : VirtualSubject or ForceTrace
        The operator: ``force(t, x, v)``, or samples indexed by step.
    params : AssistParams, optional
        The servo's ``servo_tau`` and the step ``dt`` (the rest is the controller's);
        defaults to ``AssistParams()``.
    """

    reports_velocity = True

    def __init__(self, source: Any, params: Any = None):
        self.source = source
        self.params = params if params is not None else AssistParams()
        self.plant = ServoPlant(self.params)
        # load the compiled steps now, not inside a trial (a subject's force is a pure
        # function of (t, x, v), so an extra call changes nothing)
        self.plant.step(0.0)
        self.plant.reset()
        if callable(getattr(source, "force", None)):
            source.force(0.0, 0.0, 0.0)
        self.k = 0
        self._force: float | None = None
        self.running = False

    @classmethod
    def from_spec(cls, spec: Mapping[str, Any], params: Any = None) -> SimulatedRig:
        """Build from ``{"subject_seed": 3, "box": "medium"}`` or ``{"force_trace": [...]}``.

        ``spec["params"]`` (a dict of `AssistParams` fields) overrides ``params``.

        Parameters
        ----------
        spec : mapping
            ``subject_seed``, ``box`` or ``force_trace``, optional ``params``.
        params : AssistParams, optional
            Servo parameters when the spec has none.

        Returns
        -------
        SimulatedRig
            The rig.
        """
        spec = dict(spec)
        if spec.get("params") is not None:
            params = AssistParams.from_dict(spec.pop("params"))
        spec.pop("params", None)
        if "force_trace" in spec:
            source = ForceTrace(list(spec.pop("force_trace")))
        else:
            seed = spec.pop("subject_seed", 0)
            box = spec.pop("box", "medium")
            source = VirtualSubject(seed, box=box)
        if spec:
            raise ValueError(f"{sorted(spec)[0]}: unknown key in a sim rig spec")
        return cls(source, params)

    # --- Rig interface ------------------------------------------------------
    def open(self) -> None:
        """Nothing to open in-process.

        Returns
        -------
        None
        """

    def start_trial(self, trial_info: Mapping[str, Any] | None = None) -> None:
        """Servo at rest at zero, the subject's clock at t = 0.

        Parameters
        ----------
        trial_info : mapping, optional
            Unused.

        Returns
        -------
        None
        """
        self.plant.reset()
        reset = getattr(self.source, "reset", None)
        if callable(reset):
            reset()
        self.k = 0
        self._force = None
        self.running = True

    def read(self) -> tuple[float, float]:
        """(force N, position m) at the current sample t_k = k·dt.

        Returns
        -------
        tuple of float
            (force N, position m).
        """
        if self._force is None:
            p = self.plant
            self._force = source_force(self.source, self.k, self.k * self.params.dt, p.x, p.v)
        return self._force, self.plant.x

    def velocity(self) -> float:
        """The servo's velocity at the current sample, m/s.

        Returns
        -------
        float
            v_k, m/s.
        """
        return self.plant.v

    def write(self, commanded_velocity_mps: float) -> None:
        """Hold the command over one step: advance the plant, move to the next sample.

        Parameters
        ----------
        commanded_velocity_mps : float
            vc_k, m/s.

        Returns
        -------
        None
        """
        if not self.running:
            return
        self.plant.step(commanded_velocity_mps)
        self.k += 1
        self._force = None

    def stop(self) -> None:
        """Zero velocity: the simulated servo is no longer driven.

        Returns
        -------
        None
        """
        self.running = False

    def close(self) -> None:
        """Nothing to close.

        Returns
        -------
        None
        """

    def provenance(self) -> dict[str, Any]:
        """What drove the trial.

        Returns
        -------
        dict
            Source type, seed, box, servo_tau, dt.
        """
        src = type(self.source).__name__
        out: dict[str, Any] = {"kind": "sim", "source": src, "servo_tau": self.params.servo_tau, "dt": self.params.dt}
        if hasattr(self.source, "seed"):
            out["seed"] = self.source.seed
        if hasattr(self.source, "box"):
            out["box"] = getattr(self.source.box, "name", str(self.source.box))
        return out
