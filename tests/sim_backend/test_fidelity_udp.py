"""The stimulus-fidelity check through the real UDP path: rig_emulator with injected faults, UdpRig, RealtimeLoop."""

import dataclasses

import numpy as np
import pytest

from sim_backend import (
    NOT_IDENTIFIABLE,
    AssistParams,
    ConstantMass,
    ExponentialMass,
    VirtualSubject,
    estimate_fidelity,
    simulate,
)
from sim_backend.fidelity import FidelityThresholds
from sim_backend.force_calibration import calibrate_force
from sim_backend.rig_calibration import RigProfile
from sim_backend.rig_emulator import RigEmulator
from sim_backend.simulated_rig import SimulatedRig
from sim_backend.trial_runner import run_trial
from sim_backend.udp_rig import UdpRig

PARAMS = AssistParams()
LAW = ConstantMass(0.5)
PROFILE = RigProfile(tare_samples=100)
DURATION = 5.0


class _TruthRig(SimulatedRig):
    """The emulator's rig, keeping the force the virtual subject really exerted at each sample."""

    def start_trial(self, trial_info=None):
        super().start_trial(trial_info)
        self.true_force = {}

    def read(self):
        f, x = super().read()
        self.true_force[self.k] = f
        return f, x


def _udp_trial(rig, law=LAW, read_timeout_s=0.02, duration=DURATION, **faults):
    """One unpaced trial over loopback UDP; returns the recording and its fidelity."""
    emu = RigEmulator(rig, PROFILE, **faults).start()
    try:
        host, port = emu.address
        spec = {
            "kind": "udp",
            "host": host,
            "port": port,
            "profile": PROFILE.to_dict(),
            "read_timeout_s": read_timeout_s,
            "lost_after_s": 0.5,
        }
        rec = run_trial(spec, PARAMS, law, duration, paced=False, max_consecutive_misses=50)
    finally:
        emu.shutdown()
    counts = {**rec.timing.to_dict(), **rec.link}
    return rec, emu, estimate_fidelity(rec.result, PARAMS, law, loop_counts=counts)


@pytest.mark.parametrize("latency_ms", [10, 20, 40])
def test_an_injected_transport_delay_is_measured_within_2_ms(latency_ms):
    # a subject's push replayed open loop: with a person in the loop 40 ms of delay makes
    # the coupled admittance unstable (the trial faults on the stroke)
    trace = simulate(PARAMS, LAW, VirtualSubject(3), DURATION).force
    rig = SimulatedRig.from_spec({"force_trace": trace.tolist()}, PARAMS)
    rec, _, fid = _udp_trial(rig, latency_s=latency_ms / 1e3)
    assert rec.fault is None
    # the estimate is the one-way delay from the command to the slider, beyond the servo
    assert fid.latency_ms == pytest.approx(latency_ms, abs=2.0)
    over = [r for r in fid.reasons if r.startswith("latency")]
    if latency_ms > 25:
        assert fid.flagged and over == [f"latency {fid.latency_ms:.1f} ms is over the limit of 20 ms"]
    elif latency_ms < 15:
        assert not over


@pytest.mark.parametrize("law", [ConstantMass(0.5), ExponentialMass(0.5, 6.0, 6.0)], ids=["constant", "exponential"])
def test_a_clean_rig_is_never_flagged(law):
    for seed in (0, 1, 2, 3):
        rig = SimulatedRig.from_spec({"subject_seed": seed, "box": "medium"}, PARAMS, law)
        # a sensor offset (found by the tare) and 5 mV (0.05 N) of noise, as on a real rig
        rec, _, fid = _udp_trial(rig, law, sensor_offset_v=0.1, noise_v=0.005, seed=seed)
        assert rec.fault is None
        assert not fid.flagged, (seed, fid.reasons)
        assert fid.identifiable
        assert abs(fid.latency_ms) <= 2.0
        assert fid.late_samples == rec.timing.misses
        # the encoder's velocity (Savitzky-Golay) instead of the servo's: within 5 %
        assert fid.apparent_m1_kg == pytest.approx(law.min_m1, rel=0.05), seed
        assert fid.apparent_friction_n == pytest.approx(PARAMS.resistance, rel=0.05), seed


def test_a_clean_one_second_trial_says_it_cannot_identify_the_mass_and_is_not_flagged():
    # A 1 s trial ends while the slider still speeds up: its acceleration is nearly the
    # resistance's constant column, and the fit read these subjects' clean runs as
    # 11-13 % light (flagged). The trial says the mass cannot be identified instead.
    for seed in (1, 5, 9):
        rig = SimulatedRig.from_spec({"subject_seed": seed, "box": "medium"}, PARAMS, LAW)
        rec, _, fid = _udp_trial(rig, sensor_offset_v=0.1, noise_v=0.005, seed=seed, duration=1.0)
        assert rec.fault is None
        assert not fid.flagged and fid.reasons == (NOT_IDENTIFIABLE,), (seed, fid.reasons)
        assert fid.identifiable is False and fid.apparent_m1_kg is None
        assert abs(fid.latency_ms) <= 2.0  # the other figures are still there


def _udp_calibration(reference_mass_kg=0.5, **world):
    """A force calibration over loopback UDP against the emulator (offset and noise as on a real rig)."""
    rig = SimulatedRig.from_spec({"subject_seed": 1, "box": "medium"}, PARAMS, LAW)
    emu = RigEmulator(rig, PROFILE, sensor_offset_v=0.1, noise_v=0.005, **world).start()
    udp = UdpRig(*emu.address, PROFILE, read_timeout_s=0.02, lost_after_s=0.5)
    try:
        return calibrate_force(udp, reference_mass_kg)
    finally:
        udp.close()
        emu.shutdown()


@pytest.mark.parametrize("scale", [0.8, 1.0, 1.2])
@pytest.mark.parametrize("reference_mass_kg", [0.2, 0.5, 2.0])
def test_the_force_calibration_measures_the_sensor_gain_within_2_percent(scale, reference_mass_kg):
    cal = _udp_calibration(reference_mass_kg, force_scale=scale, seed=7)
    assert cal.gain == pytest.approx(scale, abs=0.02)
    # the sensor's 0.1 V offset is in both readings and cancels; 5 mV of noise is 0.05 N
    assert cal.noise_n == pytest.approx(0.05, rel=0.2)
    assert cal.loaded_samples == 1000 and cal.tare_samples == 500
    flagged = abs(cal.gain - 1.0) > FidelityThresholds().force_gain_rel
    assert flagged is (scale != 1.0)


def test_the_simulated_rig_calibrates_to_exactly_one():
    rig = SimulatedRig.from_spec({"subject_seed": 1, "box": "medium"}, PARAMS, LAW)
    assert calibrate_force(rig, 0.5).gain == pytest.approx(1.0, abs=1e-12)


def test_a_reference_mass_out_of_range_is_refused_naming_the_field():
    rig = SimulatedRig.from_spec({"subject_seed": 1}, PARAMS)
    for bad in (-1.0, 0.0, 1e308, float("nan"), "0.5"):
        with pytest.raises(ValueError, match="reference_mass_kg"):
            calibrate_force(rig, bad)


@pytest.mark.parametrize("scale", [0.8, 1.2])
def test_a_mis_scaled_force_sensor_is_caught_by_the_calibration_not_by_the_trial(scale):
    rig = _TruthRig.from_spec({"subject_seed": 1, "box": "medium"}, PARAMS, LAW)
    rec, emu, fid = _udp_trial(rig, force_scale=scale)
    assert rec.fault is None
    # The host's recorded force is the mis-scaled one, and the controller moved the
    # slider for exactly that force: force and motion agree with the commanded m1, so
    # the host's own signals cannot show the error; the force calibration with a
    # reference weight on the same sensor does (docs/rig.md, "Force calibration").
    assert fid.apparent_m1_kg == pytest.approx(LAW.m1, rel=0.03)
    assert not fid.flagged
    gain = _udp_calibration(force_scale=scale).gain
    assert gain == pytest.approx(scale, abs=0.02)
    assert abs(gain - 1.0) > FidelityThresholds().force_gain_rel  # the session's trials are flagged
    # The subject's real force against the same motion is the inertia the subject felt:
    # m1 / scale, 25 % heavier (0.8) or 17 % lighter (1.2), which the calibration's gain
    # predicts: m1 / gain.
    true = np.array([emu.rig.true_force[k] for k in range(len(rec.result))])
    felt = estimate_fidelity(dataclasses.replace(rec.result, force=true), PARAMS, LAW)
    assert felt.apparent_m1_kg == pytest.approx(LAW.m1 / scale, rel=0.03)
    assert felt.apparent_m1_kg == pytest.approx(LAW.m1 / gain, rel=0.04)
    side = "above" if scale < 1 else "below"
    assert felt.flagged and felt.reasons[0].startswith("apparent m1") and side in felt.reasons[0]


def test_delayed_samples_count_as_late_samples_not_as_latency():
    rig = SimulatedRig.from_spec({"subject_seed": 3, "box": "medium"}, PARAMS, LAW)
    # every 100th sample 10 ms late: the host gives up on it after 2 ms and holds the
    # previous one (a deadline miss), so about 50 of the 5,000 samples are late
    rec, emu, fid = _udp_trial(rig, read_timeout_s=0.002, delay_every=100, delay_s=0.01)
    assert rec.fault is None
    assert fid.late_samples == rec.timing.misses >= emu.counts["delayed"] // 2 > 20
    assert fid.flagged and f"{fid.late_samples} late or missed samples, over the limit of 20" in fid.reasons
    # one held sample in a hundred is no delay of the stream
    assert abs(fid.latency_ms) <= 2.0
