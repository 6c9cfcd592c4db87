"""An in-process rig: the simulated servo plant driven by a virtual subject or a force trace.

Driven unpaced by `RealtimeLoop` it gives the samples of `simulate` (same force steps,
same plant steps, same order); paced, it stands in for the hardware at 1 kHz.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from . import kernel
from .controller import ServoPlant
from .force_calibration import STANDARD_GRAVITY
from .params import AssistParams, MassLaw, law_from_dict
from .simulate import law_vector
from .sources import ForceTrace
from .subjects import Operator, VirtualSubject

__all__ = ["SimulatedRig"]


class SimulatedRig:
    """`Rig` made of a `ServoPlant` and a force source, in SI units (no calibration).

    Parameters
    ----------
    source : VirtualSubject or ForceTrace
        The operator (its hand, `VirtualSubject.operator`, is stepped once per sample),
        or samples indexed by step.
    params : AssistParams, optional
        The servo's ``servo_tau`` and the step ``dt`` (the rest is the controller's);
        defaults to ``AssistParams()``.
    law : ConstantMass or ExponentialMass, optional
        The trial's mass law: the inertia a virtual operator feels. The rig follows the
        law's trigger from the commands it is sent, as the controller does (the
        percept is modeled from the stimulus, not estimated from the samples). Without
        one (an emulator that does not know the host's law) the operator feels the
        inertia it expects and moves at its own pace.
    """

    reports_velocity = True

    def __init__(self, source: Any, params: Any = None, law: MassLaw | None = None):
        self.source = source
        self.params = params if params is not None else AssistParams()
        self.law = law
        self.plant = ServoPlant(self.params)
        self._lv = law_vector(law) if law is not None else None
        self._op: Operator | None = source.operator(self.params.dt) if isinstance(source, VirtualSubject) else None
        # load the compiled steps now, not inside a trial
        self.plant.step(0.0)
        self.plant.reset()
        if self._op is not None:
            self._op.force(0.0, 0.0, 0.0, 1.0)
            if self._lv is not None:
                kernel.mass_sample(self._lv, 0, self.params.dt, 0.0, False, 0.0)
        self._samples = None if self._op is not None else getattr(source, "samples", source)
        self.k = 0
        self._force: float | None = None
        self._reset_feel()
        self.running = False

    def _reset_feel(self) -> None:
        self._triggered = False
        self._t_on = 0.0
        if self._lv is not None:
            lv = self._lv
            self._m1 = float(lv[1] if lv[0] == 0.0 else lv[1] + lv[2])
        elif self._op is not None:
            self._m1 = float(self.source.parameters["expected_inertia"])
        else:
            self._m1 = 0.0

    @classmethod
    def from_spec(cls, spec: Mapping[str, Any], params: Any = None, law: MassLaw | None = None) -> SimulatedRig:
        """Build from ``{"subject_seed": 3, "box": "medium"}`` or ``{"force_trace": [...]}``.

        ``spec["params"]`` (a dict of `AssistParams` fields) overrides ``params``, and
        ``spec["law"]`` (a mass law's ``to_dict()``) overrides ``law``.

        Parameters
        ----------
        spec : mapping
            ``subject_seed``, ``box`` or ``force_trace``, optional ``params``, ``law``.
        params : AssistParams, optional
            Servo parameters when the spec has none.
        law : ConstantMass or ExponentialMass, optional
            The trial's mass law when the spec has none.

        Returns
        -------
        SimulatedRig
            The rig.
        """
        spec = dict(spec)
        if spec.get("params") is not None:
            params = AssistParams.from_dict(spec.pop("params"))
        spec.pop("params", None)
        if spec.get("law") is not None:
            law = law_from_dict(spec.pop("law"))
        spec.pop("law", None)
        if "force_trace" in spec:
            source = ForceTrace(list(spec.pop("force_trace")))
        else:
            seed = spec.pop("subject_seed", 0)
            box = spec.pop("box", "medium")
            source = VirtualSubject(seed, box=box)
        if spec:
            raise ValueError(f"{sorted(spec)[0]}: unknown key in a sim rig spec")
        return cls(source, params, law)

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
        if self._op is not None:
            self._op.reset()
        self._reset_feel()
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
            p, k = self.plant, self.k
            if self._op is not None:
                self._force = self._op.force(k * self.params.dt, p.x, p.v, self._m1)
            else:
                self._force = float(self._samples[k]) if k < len(self._samples) else 0.0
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
        if self._lv is not None:
            self._m1, self._triggered, self._t_on = kernel.mass_sample(
                self._lv, self.k, self.params.dt, float(commanded_velocity_mps), self._triggered, self._t_on
            )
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

    def hold_still(self, reference_mass_kg: float | None = None) -> float:
        """A static force reading between trials: the reference weight's, or nothing.

        The simulated sensor reads true: the weight ``m·g`` with no offset or noise.

        Parameters
        ----------
        reference_mass_kg : float or None
            The weight on the sensor, kg (None: nothing on it).

        Returns
        -------
        float
            The force, N.
        """
        self.running = False
        return 0.0 if reference_mass_kg is None else float(reference_mass_kg) * STANDARD_GRAVITY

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
        if self._op is not None:
            out["felt_law"] = self.law.to_dict() if self.law is not None else None
        return out
