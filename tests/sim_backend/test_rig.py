"""The Rig interface, make_rig specs and SimulatedRig against simulate (rig.py, simulated_rig.py)."""

import numpy as np
import pytest

from sim_backend import AssistParams, ConstantMass, ExponentialMass, ForceTrace, VirtualSubject, simulate
from sim_backend.realtime_loop import SIGNALS
from sim_backend.rig import Rig
from sim_backend.rig_factory import make_rig
from sim_backend.simulated_rig import SimulatedRig
from sim_backend.trial_runner import run_trial
from sim_backend.udp_rig import UdpRig

PARAMS = AssistParams()


def test_rigs_satisfy_the_interface():
    assert isinstance(make_rig({"kind": "sim", "subject_seed": 1}), Rig)
    assert isinstance(make_rig({"kind": "udp", "port": 9}), UdpRig)


@pytest.mark.parametrize(
    "spec, message",
    [
        ({"kind": "serial"}, "^kind: must be one of"),
        ({"kind": "udp"}, "^port: required"),
        ({"kind": "sim", "seed": 1}, "^seed: unknown key"),
        ({"kind": "udp", "port": 9, "profile": {"tare_samples": -1}}, "^tare_samples"),
    ],
)
def test_bad_specs_name_the_field(spec, message):
    with pytest.raises(ValueError, match=message):
        make_rig(spec)


@pytest.mark.parametrize(
    "law, source",
    [
        (ConstantMass(0.5), {"subject_seed": 3, "box": "medium"}),
        (ExponentialMass(final=1.0, amplitude=6.0, rate=6.0), {"subject_seed": 7, "box": "large"}),
        (ConstantMass(1.5), {"force_trace": [2.0] * 300 + [-2.0] * 300}),
    ],
)
def test_unpaced_simulated_rig_gives_the_samples_of_simulate(law, source):
    """Reference: simulate(); tolerance 1e-12 (the same compiled steps in the same order)."""
    if "force_trace" in source:
        ref = simulate(PARAMS, law, ForceTrace(source["force_trace"]), 2.0)
    else:
        ref = simulate(PARAMS, law, VirtualSubject(source["subject_seed"], box=source["box"]), 2.0)
    rec = run_trial({"kind": "sim", **source}, PARAMS, law, 2.0, paced=False)
    assert rec.fault is None and ref.fault is None
    assert len(rec.result) == len(ref) == 2001
    for name in SIGNALS:
        np.testing.assert_allclose(getattr(rec.result, name), getattr(ref, name), rtol=0, atol=1e-12, err_msg=name)
    assert rec.result.t_on == ref.t_on


def test_stroke_fault_matches_simulate():
    push = ForceTrace([5.0] * 3000)
    ref = simulate(PARAMS, ConstantMass(0.5), push, 3.0)
    rec = run_trial(SimulatedRig(push, PARAMS), PARAMS, ConstantMass(0.5), 3.0, paced=False)
    assert ref.fault is not None and ref.fault.reason == "stroke exceeded"
    assert rec.fault.reason == ref.fault.reason and rec.fault.step == ref.fault.step
    np.testing.assert_allclose(rec.result.x, ref.x, rtol=0, atol=1e-12)


def test_simulated_rig_stops_driving_the_servo():
    rig = SimulatedRig(ForceTrace([1.0] * 10), PARAMS)
    rig.start_trial()
    rig.read()
    rig.write(0.1)
    x = rig.read()[1]
    rig.stop()
    rig.write(0.1)
    assert rig.read()[1] == x


def test_simulated_operator_feels_the_law_of_the_spec_or_its_expected_inertia():
    # a spec's "law" is what the virtual operator feels; without any law (an emulator
    # that does not know the host's) it feels the inertia it expects
    vs = VirtualSubject(3, box="medium")
    ref = simulate(PARAMS, ConstantMass(0.5), vs, 2.0)
    spec = {"kind": "sim", "subject_seed": 3, "box": "medium", "law": ConstantMass(0.5).to_dict()}
    rig = make_rig(spec, PARAMS, ExponentialMass(0.5, 6.0, 6.0))  # the spec's law wins
    rec = run_trial(rig, PARAMS, ConstantMass(0.5), 2.0, paced=False)
    np.testing.assert_array_equal(rec.result.force, ref.force)
    blind = run_trial(SimulatedRig(vs, PARAMS), PARAMS, ConstantMass(0.5), 2.0, paced=False)
    assert blind.fault is None and not np.array_equal(blind.result.force, ref.force)
    assert blind.provenance["felt_law"] is None and rec.provenance["felt_law"] == ConstantMass(0.5).to_dict()
