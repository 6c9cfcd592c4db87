"""The interface between the real-time loop and a rig (real over UDP, or simulated).

A rig is sampled once a step: `read()` gives the calibrated force and slider position
for the current sample, `write()` sends the commanded velocity that is held until the
next one. The implementations are `sim_backend.simulated_rig.SimulatedRig` and
`sim_backend.udp_rig.UdpRig`; `sim_backend.rig_factory.make_rig` builds either from a
picklable spec.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

__all__ = ["Rig", "RigError", "RigLost", "SampleTimeout"]


class RigError(Exception):
    """Anything that stops a rig from being driven."""


class RigLost(RigError):
    """The rig stopped answering (or reported a fault); the trial must be faulted."""


class SampleTimeout(RigError):
    """This step's sample did not arrive in time: a deadline miss, not (yet) a lost rig.

    The loop holds the previous sample for the step and counts the miss; a run of them
    faults the trial.
    """


@runtime_checkable
class Rig(Protocol):
    """What `RealtimeLoop` drives.

    Call order: ``open()``, then per trial ``start_trial(info)`` and, each step,
    ``read()`` followed by ``write(vc)``; ``stop()`` when the trial ends or faults;
    ``close()`` at the end. ``read`` may raise `SampleTimeout` (a miss) or `RigLost`.

    Optional extras the loop uses when present:

    - ``velocity() -> float``: the slider's true velocity at the current sample (a
      simulated servo has it; a real rig's velocity is estimated from the encoder).
    - ``stats() -> dict``: link counters (dropped, late, ...) for the trial record.
    - ``provenance() -> dict``: calibration and rig facts for the trial record.
    - ``hold_still(reference_mass_kg) -> float``: between trials, command zero velocity
      and return one static force reading, N (the force calibration,
      `sim_backend.force_calibration`). ``reference_mass_kg`` says what is on the
      sensor: the reference weight of that mass, or nothing (None). A real rig reads
      whatever is physically there; a simulated one puts that weight on its sensor.

    Parameters
    ----------
    args, kwargs
        Whatever the implementation takes (see `sim_backend.rig_factory.make_rig` for the specs).
    """

    def open(self) -> None:
        """Connect to the rig (idempotent).

        Returns
        -------
        None
        """

    def start_trial(self, trial_info: Mapping[str, Any] | None = None) -> None:
        """Prepare a trial (tare, zero the encoder) and make sample 0 available.

        Parameters
        ----------
        trial_info : mapping, optional
            The trial's facts, for the rig's log.

        Returns
        -------
        None
        """

    def read(self) -> tuple[float, float]:
        """The current sample, calibrated.

        Returns
        -------
        tuple of float
            (force N, position m).
        """

    def write(self, commanded_velocity_mps: float) -> None:
        """Send the command to hold until the next sample.

        Parameters
        ----------
        commanded_velocity_mps : float
            vc_k, m/s.

        Returns
        -------
        None
        """

    def stop(self) -> None:
        """Command zero velocity and end the trial.

        Returns
        -------
        None
        """

    def close(self) -> None:
        """Release the connection.

        Returns
        -------
        None
        """
