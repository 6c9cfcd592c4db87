"""Virtual subjects: a closed-loop operator model and its answers to the lab's instruments.

The operator (docs/sim_backend.md, "The virtual operator"): a minimum-jerk reach of distance D over T from
an onset, then a hold and a release; hand impedance (stiffness K, damping B) around the
planned path; a feed-forward force ``m_ff * a_p`` planned for the box's visually
expected weight ``m_exp = expected_density * volume`` (Gordon et al. 1991). The
expected weight also sets the vigour of the plan: ``D = D_subject * (m_exp /
m_ref)^vigor_exponent`` (a box that looks heavier is pushed harder and farther),
clipped to the reach range. Every effect is a field of :class:`Cohort`; each
subject's variation is drawn from its seed.
"""

from __future__ import annotations

import math

import numpy as np

from . import kernel
from .boxes import BOXES, Box
from .cohort import DEFAULT_COHORT, PERFORMANCE_CRITERIA, Cohort
from .metrics import trial_metrics
from .params import AssistParams, ConstantMass, ExponentialMass, MassLaw
from .simulate import simulate

__all__ = ["VirtualSubject", "default_cohort_subjects"]

# drawn per subject, in this order, independent of the box (so one seed is one person)
_DRAWN = (
    "reach_distance_base",
    "reach_duration",
    "onset",
    "hold",
    "stiffness",
    "damping",
    "maneuver_bias",
    "performance_bias",
    "perceived_bias",
)
_DERIVED = ("reach_distance", "feedforward_mass", "release_ramp")


def _criterion_index(criterion: str) -> int:
    try:
        return PERFORMANCE_CRITERIA.index(criterion)
    except ValueError:
        raise ValueError(f"criterion must be one of {PERFORMANCE_CRITERIA}, got {criterion!r}") from None


def _check_rng(rng) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or isinstance(rng, (int, np.integer)):
        return np.random.default_rng(rng)
    raise TypeError("rng must be a numpy Generator or an int seed")


class VirtualSubject:
    """A closed-loop virtual operator drawn from a cohort.

    Parameters
    ----------
    seed : int
        Subject seed: draws the subject's plan, impedance and rating biases (the same
        seed is the same person for every box).
    box : {"large", "medium", "small"} or Box, default "medium"
        Box pushed in the trial.
    cohort : Cohort, optional
        Population parameters; default :data:`DEFAULT_COHORT`.
    **overrides : float
        Replace drawn or derived values: ``reach_distance``, ``reach_duration``,
        ``onset``, ``hold``, ``stiffness``, ``damping``, ``feedforward_mass``,
        ``release_ramp``, ``maneuver_bias``, ``performance_bias``, ``perceived_bias``.

    Attributes
    ----------
    parameters : dict
        The subject's values (drawn, derived, overridden).

    Examples
    --------
    >>> vs = VirtualSubject(3, box="large")
    >>> round(vs.force(0.0, 0.0, 0.0), 6)
    0.0
    """

    def __init__(self, seed: int, box: str | Box = "medium", cohort: Cohort | None = None, **overrides: float):
        self.seed = int(seed)
        if isinstance(box, str):
            if box not in BOXES:
                raise ValueError(f"box must be one of {sorted(BOXES)} or a Box, got {box!r}")
            box = BOXES[box]
        if not isinstance(box, Box):
            raise TypeError("box must be a name or a Box")
        self.box = box
        self.cohort = cohort if cohort is not None else DEFAULT_COHORT
        unknown = set(overrides) - set(_DRAWN) - set(_DERIVED)
        if unknown:
            raise ValueError(f"unknown override(s): {sorted(unknown)}")
        self._given = {k: float(v) for k, v in overrides.items()}
        c = self.cohort
        rng = np.random.default_rng(self.seed)
        drawn = {
            "reach_distance_base": rng.normal(c.reach_distance_mean, c.reach_distance_sd),
            "reach_duration": rng.uniform(c.reach_duration_min, c.reach_duration_max),
            "onset": rng.uniform(c.onset_min, c.onset_max),
            "hold": rng.uniform(c.hold_min, c.hold_max),
            "stiffness": c.stiffness_median * math.exp(c.stiffness_log_sd * rng.standard_normal()),
            "damping": c.damping_median * math.exp(c.damping_log_sd * rng.standard_normal()),
            "maneuver_bias": c.maneuver_bias_sd * rng.standard_normal(),
            "performance_bias": c.performance_bias_sd * rng.standard_normal(),
            "perceived_bias": math.exp(c.perceived_bias_log_sd * rng.standard_normal()),
        }
        drawn.update({k: float(v) for k, v in overrides.items() if k in _DRAWN})
        m_exp = c.expected_weight(box)
        m_ref = c.expected_weight(BOXES[c.reference_box])
        distance = drawn["reach_distance_base"] * (m_exp / m_ref) ** c.vigor_exponent
        derived = {
            "reach_distance": float(np.clip(distance, c.reach_distance_min, c.reach_distance_max)),
            "feedforward_mass": c.feedforward_gain * m_exp,
            "release_ramp": c.release_ramp,
        }
        derived.update({k: float(v) for k, v in overrides.items() if k in _DERIVED})
        self.parameters: dict[str, float] = {k: float(v) for k, v in {**drawn, **derived}.items()}
        self.expected_weight = m_exp
        p = self.parameters
        for name in ("reach_duration", "stiffness", "release_ramp"):
            if not p[name] > 0 and not (name == "release_ramp" and p[name] == 0):
                raise ValueError(f"{name} must be > 0")
        self._vector = np.array(
            [
                p["onset"],
                p["reach_duration"],
                p["reach_distance"],
                p["stiffness"],
                p["damping"],
                p["feedforward_mass"],
                p["onset"] + p["reach_duration"] + p["hold"],
                p["release_ramp"],
            ],
            dtype=np.float64,
        )
        self._vector.setflags(write=False)

    def __repr__(self) -> str:
        return f"VirtualSubject(seed={self.seed}, box={self.box.name!r})"

    @property
    def release_time(self) -> float:
        """Time the release starts, s."""
        return float(self._vector[6])

    def vector(self) -> np.ndarray:
        """Pack the subject for the compiled kernel.

        Returns
        -------
        numpy.ndarray
            Values in ``kernel.SUBJECT_FIELDS`` order.
        """
        return self._vector

    def kernel_source(self) -> tuple[int, np.ndarray, np.ndarray]:
        """Pack the source for the compiled kernel.

        Returns
        -------
        tuple
            ``(mode=1, unused trace, subject vector)``.
        """
        return 1, np.zeros(0), self._vector

    def with_box(self, box: str | Box) -> VirtualSubject:
        """The same person (same seed, cohort and overrides) with another box.

        Parameters
        ----------
        box : str or Box
            The box.

        Returns
        -------
        VirtualSubject
            A new subject.
        """
        return VirtualSubject(self.seed, box, self.cohort, **self._given)

    def force(self, t: float, x: float, v: float) -> float:
        """The operator's load force at a sample (same numbers as the compiled closed loop).

        Parameters
        ----------
        t : float
            Sample time, s.
        x : float
            Slider position sample, m.
        v : float
            Slider velocity sample, m/s.

        Returns
        -------
        float
            Load force, N.
        """
        return kernel.subject_force(float(t), float(x), float(v), self._vector)

    # ----------------------------------------------------------------- instruments

    def rate_maneuverability(self, result, params: AssistParams, law: MassLaw, *, rng) -> int:
        """Rate the trial's maneuverability on the 5-point scale (+2 very easy .. -2 very uneasy).

        Latent score (Table 2's pattern): ``maneuver_intercept + maneuver_m1_slope *
        (m1_eff - 0.5) + maneuver_m2_slope * (m2 - 0.03) / 0.03 + subject bias +
        noise``, rounded and clipped; ``m1_eff`` is the mean m1 while the slider moves
        (``|v|`` > 5 % of its peak), so a decaying law rates like its felt inertia.
        A faulted run rates -2.

        Parameters
        ----------
        result : SimResult
            The trial.
        params : AssistParams
            Its rig parameters.
        law : ConstantMass or ExponentialMass
            Its mass law.
        rng : numpy.random.Generator or int
            Trial randomness.

        Returns
        -------
        int
            Score in -2..+2.
        """
        rng = _check_rng(rng)
        c = self.cohort
        noise = rng.standard_normal()
        if result.fault is not None:
            return -2
        m1_eff = _moving_mean_m1(result, law)
        latent = (
            c.maneuver_intercept
            + c.maneuver_m1_slope * (m1_eff - 0.5)
            + c.maneuver_m2_slope * (params.m2 - 0.03) / 0.03
            + self.parameters["maneuver_bias"]
            + c.maneuver_noise_sd * noise
        )
        return int(np.clip(np.rint(latent), -2, 2))

    def rate_performance(self, result, params: AssistParams, law: MassLaw, criterion: str, *, rng) -> int:
        """Rate the system on one criterion, 7-point (+3 best .. 0 alike .. -3 worst).

        The reference is the subject's own trial under ``ConstantMass(final)`` (the
        Experiment-1 condition the novel control is compared with). Latent score
        ``criterion bias + performance_force_weight ln(PLF_ref / PLF) +
        performance_accel_weight ln(a_ref / a) + subject bias + noise``: lower peak load
        force and acceleration rate higher. A faulted run rates -3.

        Parameters
        ----------
        result : SimResult
            The trial.
        params : AssistParams
            Its rig parameters.
        law : ConstantMass or ExponentialMass
            Its mass law.
        criterion : str
            One of ``PERFORMANCE_CRITERIA``.
        rng : numpy.random.Generator or int
            Trial randomness.

        Returns
        -------
        int
            Score in -3..+3.
        """
        idx = _criterion_index(criterion)
        rng = _check_rng(rng)
        c = self.cohort
        noise = rng.standard_normal()
        if result.fault is not None:
            return -3
        final = law.final if isinstance(law, ExponentialMass) else law.m1
        duration = float(result.t[-1] - result.t[0]) if len(result.t) > 1 else 5.0
        ref = trial_metrics(simulate(params, ConstantMass(final), self, duration))
        met = trial_metrics(result)
        tiny = 1e-12
        latent = (
            c.performance_criterion_bias[idx]
            + c.performance_force_weight * math.log((ref.peak_load_force + tiny) / (met.peak_load_force + tiny))
            + c.performance_accel_weight * math.log((ref.peak_acceleration + tiny) / (met.peak_acceleration + tiny))
            + self.parameters["performance_bias"]
            + c.performance_noise_sd * noise
        )
        return int(np.clip(np.rint(latent), -3, 3))

    def perceived_weight_kg(self, params: AssistParams, *, rng) -> float:
        """Perceived weight of the box, kg: ``perceived_fraction * m2`` with noise.

        A per-subject log-normal bias and a per-trial Weber-law noise (relative SD
        ``weber_fraction``); the box's size has no effect (Fig. 8, F(2,18) < 1).

        Parameters
        ----------
        params : AssistParams
            Rig parameters (m2 is used).
        rng : numpy.random.Generator or int
            Trial randomness.

        Returns
        -------
        float
            Perceived weight, kg (> 0).
        """
        rng = _check_rng(rng)
        c = self.cohort
        mean = c.perceived_fraction * params.m2 * self.parameters["perceived_bias"]
        return float(mean * math.exp(c.weber_fraction * rng.standard_normal()))

    def judge_weight(self, params: AssistParams, reference_kg: float, *, rng, allow_same: bool = True) -> str:
        """Compare the box with a reference weight (method of constant stimuli).

        Parameters
        ----------
        params : AssistParams
            Rig parameters (m2 sets the perceived weight).
        reference_kg : float
            Reference weight, kg (> 0).
        rng : numpy.random.Generator or int
            Trial randomness.
        allow_same : bool, default True
            Allow "same" (within ``same_band`` of the reference); False forces a
            heavier/lighter choice.

        Returns
        -------
        str
            ``"heavier"``, ``"same"`` or ``"lighter"``: the BOX relative to the reference.
        """
        if not reference_kg > 0:
            raise ValueError("reference_kg must be > 0")
        perceived = self.perceived_weight_kg(params, rng=rng)
        if allow_same and abs(perceived - reference_kg) <= self.cohort.same_band * reference_kg:
            return "same"
        return "heavier" if perceived > reference_kg else "lighter"


def _moving_mean_m1(result, law: MassLaw) -> float:
    if isinstance(law, ConstantMass):
        return float(law.m1)
    v = np.abs(result.v)
    peak = v.max() if v.size else 0.0
    if not peak > 0:
        return float(law.final + law.amplitude)
    moving = v > 0.05 * peak
    return float(np.mean(result.m1[moving]))


def default_cohort_subjects(n: int = 10, box: str | Box = "medium", first_seed: int = 0) -> list[VirtualSubject]:
    """The default cohort's first n subjects (seeds ``first_seed .. first_seed + n - 1``).

    Parameters
    ----------
    n : int, default 10
        Number of subjects.
    box : str or Box, default "medium"
        Box.
    first_seed : int, default 0
        First seed.

    Returns
    -------
    list of VirtualSubject
        The subjects.
    """
    return [VirtualSubject(s, box) for s in range(first_seed, first_seed + n)]
