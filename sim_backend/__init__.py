"""Numerical model of the 1-DOF power-assist rig: sampled admittance control, servo, virtual subjects.

The model is DOMAIN.md "The model"; every run goes through the compiled kernel
(:mod:`sim_backend.kernel`). See docs/sim_backend.md.
"""

# The real-time rig path (docs/rig.md).
from .calibration import RigProfile  # noqa: E402
from .controller import Controller, ServoPlant
from .metrics import TrialMetrics, trial_metrics
from .params import (
    AssistParams,
    ConstantMass,
    ExponentialMass,
    law_from_dict,
    loop_spectral_radius,
    stability_report,
)
from .realtime import RealtimeLoop, TrialRecording, run_trial  # noqa: E402
from .rig import Rig, RigError, RigLost, make_rig  # noqa: E402
from .simulate import BatchResult, Fault, ForceTrace, SimResult, simulate, simulate_batch
from .simulated_rig import SimulatedRig  # noqa: E402
from .subjects import BOXES, DEFAULT_COHORT, PERFORMANCE_CRITERIA, Box, Cohort, VirtualSubject
from .udp import UdpRig  # noqa: E402

__all__ = [
    "AssistParams",
    "ConstantMass",
    "ExponentialMass",
    "law_from_dict",
    "loop_spectral_radius",
    "stability_report",
    "ForceTrace",
    "Fault",
    "SimResult",
    "BatchResult",
    "simulate",
    "simulate_batch",
    "TrialMetrics",
    "trial_metrics",
    "Controller",
    "ServoPlant",
    "Box",
    "BOXES",
    "Cohort",
    "DEFAULT_COHORT",
    "PERFORMANCE_CRITERIA",
    "VirtualSubject",
    "Rig",
    "RigError",
    "RigLost",
    "make_rig",
    "RigProfile",
    "RealtimeLoop",
    "TrialRecording",
    "run_trial",
    "SimulatedRig",
    "UdpRig",
]
