"""The force calibration: the force sensor's gain checked against a reference weight of known mass.

A mis-scaled force sensor cannot be seen in a trial's own signals: the admittance
controller moves the slider for the force it measures, so the recorded force and motion
agree with the commanded inertia while the subject feels ``m1 / gain``. A known weight
on the sensor is the independent reference: with the rig holding still, the sensor
should read its weight ``m·g`` above the reading with nothing on it.

`calibrate_force` drives a rig's ``hold_still`` (the `Rig` interface's optional extra):
about a second of readings with the weight on, then, once the weight has been lifted
off, half a second of the tare with nothing on it. The gain is
``(mean loaded − mean tare) / (m·g)``, with g the standard gravity (docs/rig.md, "Force
calibration").
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

__all__ = [
    "STANDARD_GRAVITY",
    "REFERENCE_MASS_RANGE_KG",
    "CalibrationError",
    "ForceCalibrationResult",
    "calibrate_force",
    "check_reference_mass",
]

#: g, m/s² (the standard value; local gravity differs from it by less than 0.3 %).
STANDARD_GRAVITY = 9.80665
#: Reference weights a rig's handle can take, kg: from a 10 g weight to a 50 kg one.
REFERENCE_MASS_RANGE_KG = (0.01, 50.0)


class CalibrationError(Exception):
    """The calibration could not be taken (the weight was not lifted off, the readings are unusable)."""


def check_reference_mass(value: Any) -> float:
    """The reference mass as a float, or ValueError naming the field and its range.

    Parameters
    ----------
    value : float
        The mass, kg.

    Returns
    -------
    float
        The mass, kg.
    """
    low, high = REFERENCE_MASS_RANGE_KG
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"reference_mass_kg: must be a number of kg, got {type(value).__name__}")
    mass = float(value)
    if not (math.isfinite(mass) and low <= mass <= high):
        raise ValueError(f"reference_mass_kg: must be between {low:g} and {high:g} kg, got {mass:g}")
    return mass


@dataclass(frozen=True)
class ForceCalibrationResult:
    """One calibration's readings and the gain they give.

    Parameters
    ----------
    reference_mass_kg : float
        The weight's mass, kg.
    gain : float
        Sensed over true force, ``(loaded_n − tare_n) / (m·g)``; 1 for a sensor that
        reads true.
    loaded_n, tare_n : float
        Mean readings with the weight on and with nothing on, N.
    noise_n : float
        Standard deviation of the loaded readings, N.
    loaded_samples, tare_samples : int
        How many readings each mean is of.
    """

    reference_mass_kg: float
    gain: float
    loaded_n: float
    tare_n: float
    noise_n: float
    loaded_samples: int
    tare_samples: int

    @property
    def error(self) -> float:
        """The relative error of the gain, ``gain − 1``."""
        return self.gain - 1.0

    def to_dict(self) -> dict[str, Any]:
        """The fields as a JSON-ready dict.

        Returns
        -------
        dict
            Field name to value.
        """
        return asdict(self)


def calibrate_force(
    rig: Any,
    reference_mass_kg: float,
    *,
    loaded_samples: int = 1000,
    tare_samples: int = 500,
    settle_samples: int = 100,
    lift_timeout_s: float = 30.0,
    period_s: float = 0.0,
) -> ForceCalibrationResult:
    """Take the force calibration on an open rig: the weight on the handle first, then nothing.

    The rig holds still throughout (``hold_still`` commands zero velocity). First
    ``loaded_samples`` readings with the reference weight on; then readings with
    nothing on until the force has fallen by a quarter of the weight's ``m·g`` (the
    experimenter lifted it off: at once on a simulated rig), ``settle_samples`` more
    while it settles, and ``tare_samples`` for the tare.

    Parameters
    ----------
    rig : Rig
        An open rig with ``hold_still`` (`SimulatedRig`, `UdpRig`), between trials.
    reference_mass_kg : float
        The weight's mass, kg (`REFERENCE_MASS_RANGE_KG`).
    loaded_samples, tare_samples, settle_samples : int
        Readings per phase (at 1 kHz: 1 s loaded, 0.5 s tare).
    lift_timeout_s : float
        How long to wait for the weight to be lifted off.
    period_s : float
        Pause between readings (0: as fast as the rig answers).

    Returns
    -------
    ForceCalibrationResult
        The readings and the gain.

    Raises
    ------
    ValueError
        For a reference mass out of range.
    CalibrationError
        When the rig has no ``hold_still``, the weight is not lifted off in time, or a
        reading is not finite.
    """
    mass = check_reference_mass(reference_mass_kg)
    hold = getattr(rig, "hold_still", None)
    if hold is None:
        raise CalibrationError(f"the {type(rig).__name__} takes no static force reading")
    weight = mass * STANDARD_GRAVITY

    def readings(n: int, on: float | None) -> np.ndarray:
        out = np.empty(n)
        for i in range(n):
            out[i] = hold(on)
            if period_s:
                time.sleep(period_s)
        return out

    loaded = readings(loaded_samples, mass)
    loaded_n = float(loaded.mean())
    deadline = time.monotonic() + lift_timeout_s
    while abs(float(hold(None)) - loaded_n) < 0.25 * weight:
        if time.monotonic() > deadline:
            raise CalibrationError(
                f"the force did not fall by a quarter of the weight's {weight:.2f} N within "
                f"{lift_timeout_s:g} s: lift the weight off the handle when the loaded reading is taken"
            )
        if period_s:
            time.sleep(period_s)
    readings(settle_samples, None)
    tare = readings(tare_samples, None)
    if not (np.isfinite(loaded).all() and np.isfinite(tare).all()):
        raise CalibrationError("a force reading is not finite")
    tare_n = float(tare.mean())
    return ForceCalibrationResult(
        reference_mass_kg=mass,
        gain=(loaded_n - tare_n) / weight,
        loaded_n=loaded_n,
        tare_n=tare_n,
        noise_n=float(loaded.std()),
        loaded_samples=int(loaded_samples),
        tare_samples=int(tare_samples),
    )
