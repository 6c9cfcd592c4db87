"""The virtual operator's motor model, compiled: the hand's force on the box, sample by sample.

The model (docs/sim_backend.md, "The virtual operator", gives its sources):

* **Plan**: a minimum-jerk equilibrium trajectory (Flash & Hogan 1985) of distance D,
  x_p = D·φ(s), whose phase s advances from the onset at the rate ω = pace / T.
* **Vigor from the felt inertia**: the operator feels the inertia m1 from the first
  sample in contact, as a percept p that follows m1 with a lag (time constant
  ``percept_tau``). Up to the inertia it expects (``expected_inertia``) it moves at its
  own pace; above it, slower: pace = (expected_inertia / p) ** vigor_exponent.
* **Force**: the inverse model of the felt object (p·a_p, plus the resistance it
  expects, ramped in with the planned velocity) and the hand's impedance around the
  plan: f = p·a_p + r_ff·min(1, v_p / v_ff) + K (x_p − x) + B (v_p − v).
* **Hold and release**: once the reach is done (s = 1) the hand holds the box for
  ``hold`` seconds, then its force fades to zero over ``release_ramp`` (raised cosine).

One trial's operator state is ``(s, p, t_release)``: the phase, the percept (negative
before the first contact sample) and the release time (infinite until the reach is
done). The compiled step is ``sim_backend.kernel._operator_force`` (every compiled
function lives in the kernel's file: numba's cache tracks changes per file); every code
path -- the kernel's closed loop, its batch, and a simulated rig's Python-side
``kernel.subject_force`` -- runs it, so all give the same numbers. This module holds
what the rest of the package needs to know about it.
"""

from __future__ import annotations

__all__ = ["OPERATOR_FIELDS", "OPERATOR_STATE"]

#: Packed operator parameters (``VirtualSubject.vector()``), in this order.
OPERATOR_FIELDS = (
    "onset",  # s, start of the reach
    "inv_reach_duration",  # 1/s, 1 / T: the phase rate at the operator's own pace
    "reach_distance",  # m, D
    "stiffness",  # N/m, K
    "damping",  # N s/m, B
    "hold",  # s, from the end of the reach to the release
    "release_ramp",  # s, the force fades to 0 over this time
    "expected_inertia",  # kg, the inertia the operator expects
    "vigor_exponent",  # pace = (expected_inertia / p) ** vigor_exponent above it
    "percept_tau",  # s, lag of the felt inertia behind m1
    "resistance_feedforward",  # N, r_ff
    "inv_feedforward_speed",  # s/m, 1 / v_ff
)
#: Per-trial operator state, in this order (``kernel.subject_force``'s ``state``).
OPERATOR_STATE = ("phase", "percept", "release_time", "percept_alpha")
