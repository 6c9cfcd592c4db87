"""Numerical model of the 1-DOF power-assist rig: sampled admittance control, servo, virtual subjects.

The model is specified in docs/model.md; every run goes through the compiled kernel
(:mod:`sim_backend.kernel`). See docs/sim_backend.md and docs/rig.md.

Layout (each module imports only those above it):

- the model: ``params`` (rig parameters, mass laws, stable region), ``kernel`` (the
  compiled step loop), ``controller`` (one step at a time);
- runs: ``results`` (result objects), ``sources`` (force traces), ``simulate`` (one
  trial), ``batch`` (many), ``metrics``, ``fidelity`` (what a trial rendered);
- virtual subjects: ``boxes``, ``cohort``, ``subjects``;
- the rig path: ``rig`` (the interface), ``simulated_rig`` and ``udp_rig`` (its
  implementations, ``wire`` the UDP format, ``rig_calibration`` the units),
  ``rig_factory`` (a rig from a spec), ``realtime_loop``, ``trial_runner``, ``lsl``,
  ``rig_emulator``;
- tools: ``cli``, ``plotting``.
"""

from .batch import simulate_batch
from .boxes import BOXES, Box
from .cohort import DEFAULT_COHORT, PERFORMANCE_CRITERIA, Cohort
from .controller import Controller, ServoPlant
from .fidelity import NOT_ENOUGH_MOTION, NOT_IDENTIFIABLE, Fidelity, FidelityThresholds, estimate_fidelity
from .metrics import TrialMetrics, trial_metrics
from .params import (
    AssistParams,
    ConstantMass,
    ExponentialMass,
    law_from_dict,
    loop_spectral_radius,
    stability_report,
)
from .realtime_loop import RealtimeLoop, TrialRecording
from .results import BatchResult, Fault, SimResult
from .rig import Rig, RigError, RigLost
from .rig_calibration import RigProfile
from .rig_factory import make_rig
from .simulate import simulate
from .simulated_rig import SimulatedRig
from .sources import ForceTrace
from .subjects import VirtualSubject
from .trial_runner import run_trial
from .udp_rig import UdpRig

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
    "Fidelity",
    "FidelityThresholds",
    "NOT_ENOUGH_MOTION",
    "NOT_IDENTIFIABLE",
    "estimate_fidelity",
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
