"""Build a rig from a picklable spec: the dispatcher over the `Rig` implementations.

A spec is a plain dict (``{"kind": "sim", ...}`` or ``{"kind": "udp", ...}``), so a trial
can be started in a process of its own; `RIG_KINDS` maps each kind to the builder of its
implementation.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from .rig import Rig
from .simulated_rig import SimulatedRig
from .udp_rig import UdpRig

__all__ = ["RIG_KINDS", "make_rig"]

#: Spec kind -> builder ``(spec without "kind", params, law) -> Rig``.
RIG_KINDS: dict[str, Callable[[Mapping[str, Any], Any, Any], Rig]] = {
    "sim": SimulatedRig.from_spec,
    "udp": UdpRig.from_spec,
}


def make_rig(spec: Mapping[str, Any] | Rig, params: Any = None, law: Any = None) -> Rig:
    """Build a rig from a picklable spec (a rig object is passed through).

    ``params`` (the trial's `AssistParams`) sets a simulated servo's ``servo_tau`` and
    ``dt`` unless the spec has its own; ``law`` (the trial's mass law) is the inertia a
    simulated rig's virtual operator feels.

    Specs
    -----
    ``{"kind": "sim", "subject_seed": 3, "box": "medium"}``
        `SimulatedRig` with a `VirtualSubject`; or ``"force_trace": [f0, f1, ...]`` for a
        `ForceTrace` instead of a subject; optional ``"params"``: a dict of
        `AssistParams` fields for the simulated servo (defaults to the trial's), and
        ``"law"``: the mass law the operator feels (defaults to the trial's).
    ``{"kind": "udp", "host": "127.0.0.1", "port": 5005, "profile": {...}, ...}``
        `UdpRig`; ``profile`` is a `RigProfile.to_dict()`; other keys are `UdpRig`
        keyword arguments (``read_timeout_s``, ``lost_after_s``, ``local_port``).

    Parameters
    ----------
    spec : mapping or Rig
        The spec (below), or a rig object, returned as it is.
    params : AssistParams, optional
        The trial's parameters.
    law : ConstantMass or ExponentialMass, optional
        The trial's mass law.

    Returns
    -------
    Rig
        The rig, not opened yet.

    Raises
    ------
    ValueError
        For a spec of unknown kind or with a bad field.
    """
    if not isinstance(spec, Mapping):
        if isinstance(spec, Rig):
            return spec
        raise ValueError(f"rig spec: must be a mapping or a Rig, got {type(spec).__name__}")
    spec = dict(spec)
    kind = spec.pop("kind", None)
    build = RIG_KINDS.get(kind)
    if build is None:
        raise ValueError(f"kind: must be one of {tuple(RIG_KINDS)}, got {kind!r}")
    return build(spec, params, law)
