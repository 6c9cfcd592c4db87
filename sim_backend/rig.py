"""The interface between the real-time loop and a rig (real over UDP, or simulated).

A rig is sampled once a step: `read()` gives the calibrated force and slider position
for the current sample, `write()` sends the commanded velocity that is held until the
next one. `make_rig(spec)` builds one from a picklable spec, so a trial can be started
in a process of its own.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

__all__ = ["Rig", "RigError", "RigLost", "SampleTimeout", "make_rig", "RIG_KINDS"]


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

    Parameters
    ----------
    args, kwargs
        Whatever the implementation takes (see `make_rig` for the specs).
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


RIG_KINDS = ("sim", "udp")


def make_rig(spec: Mapping[str, Any] | Rig, params: Any = None) -> Rig:
    """Build a rig from a picklable spec (a rig object is passed through).

    ``params`` (the trial's `AssistParams`) sets a simulated servo's ``servo_tau`` and
    ``dt`` unless the spec has its own.

    Specs
    -----
    ``{"kind": "sim", "subject_seed": 3, "box": "medium"}``
        `SimulatedRig` with a `VirtualSubject`; or ``"force_trace": [f0, f1, ...]`` for a
        `ForceTrace` instead of a subject; optional ``"params"``: a dict of
        `AssistParams` fields for the simulated servo (defaults to the trial's).
    ``{"kind": "udp", "host": "127.0.0.1", "port": 5005, "profile": {...}, ...}``
        `UdpRig`; ``profile`` is a `RigProfile.to_dict()`; other keys are `UdpRig`
        keyword arguments (``read_timeout_s``, ``lost_after_s``, ``local_port``).

    Parameters
    ----------
    spec : mapping or Rig
        The spec (below), or a rig object, returned as it is.
    params : AssistParams, optional
        The trial's parameters.

    Returns
    -------
    Rig
        The rig, not opened yet.
    """
    if not isinstance(spec, Mapping):
        if isinstance(spec, Rig):
            return spec
        raise ValueError(f"rig spec: must be a mapping or a Rig, got {type(spec).__name__}")
    spec = dict(spec)
    kind = spec.pop("kind", None)
    if kind == "sim":
        from .simulated_rig import SimulatedRig

        return SimulatedRig.from_spec(spec, params)
    if kind == "udp":
        from .calibration import RigProfile
        from .udp import UdpRig

        host = spec.pop("host", "127.0.0.1")
        if "port" not in spec:
            raise ValueError("port: required for a udp rig")
        port = spec.pop("port")
        profile = RigProfile.from_dict(spec.pop("profile", {}) or {})
        return UdpRig(host, port, profile, **spec)
    raise ValueError(f"kind: must be one of {RIG_KINDS}, got {kind!r}")
