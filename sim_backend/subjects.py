"""Virtual subjects: a closed-loop operator model and its answers to the lab's instruments.

The operator (DOMAIN.md, "Known gaps"): a minimum-jerk reach of distance D over T from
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
from dataclasses import dataclass

import numpy as np

from . import kernel
from .params import AssistParams, ConstantMass, ExponentialMass, MassLaw

__all__ = [
    "Box",
    "BOXES",
    "Cohort",
    "DEFAULT_COHORT",
    "VirtualSubject",
    "PERFORMANCE_CRITERIA",
    "default_cohort_subjects",
]

PERFORMANCE_CRITERIA = ("motion", "mobility", "stability", "safety", "naturalness", "ease_of_use")


@dataclass(frozen=True)
class Box:
    """A power-assisted object's box.

    Parameters
    ----------
    name : str
        Label, e.g. ``"large"``.
    length_cm, width_cm, height_cm : float
        Outer dimensions, cm (all > 0).
    """

    name: str
    length_cm: float
    width_cm: float
    height_cm: float

    def __post_init__(self) -> None:
        for f in ("length_cm", "width_cm", "height_cm"):
            if not getattr(self, f) > 0:
                raise ValueError(f"{f} must be > 0")

    @property
    def volume_m3(self) -> float:
        """Volume, m^3."""
        return self.length_cm * self.width_cm * self.height_cm * 1e-6


#: The chapter's boxes.
BOXES = {
    "large": Box("large", 16.0, 6.0, 5.0),
    "medium": Box("medium", 12.0, 6.0, 5.0),
    "small": Box("small", 8.6, 6.0, 5.0),
}


@dataclass(frozen=True)
class Cohort:
    """Parameters of a population of virtual subjects (defaults: the calibrated cohort).

    Parameters
    ----------
    expected_density : float, default 600.0
        Density the eye assigns to a box, kg/m^3: expected weight ``m_exp =
        expected_density * volume`` (large 0.288, medium 0.216, small 0.155 kg).
    reference_box : str, default "medium"
        Box whose expected weight ``m_ref`` leaves the planned distance unscaled.
    reach_distance_mean, reach_distance_sd : float, default 0.134, 0.006
        Normal distribution of a subject's planned distance for the reference box, m.
    reach_distance_min, reach_distance_max : float, default 0.10, 0.16
        Range the planned distance is clipped to, m.
    vigor_exponent : float, default 0.5
        Planned distance grows as ``(m_exp / m_ref) ** vigor_exponent``.
    reach_duration_min, reach_duration_max : float, default 1.7, 2.0
        Uniform range of the reach duration T, s.
    onset_min, onset_max : float, default 0.3, 0.6
        Uniform range of the reach onset, s.
    hold_min, hold_max : float, default 1.0, 2.0
        Uniform range of the hold after the reach, s.
    release_ramp : float, default 0.1
        The hand's force fades to zero over this time at the release (raised cosine), s.
    stiffness_median, stiffness_log_sd : float, default 250.0, 0.2
        Log-normal hand stiffness K around the plan, N/m.
    damping_median, damping_log_sd : float, default 12.0, 0.2
        Log-normal hand damping B, N s/m.
    feedforward_gain : float, default 1.0
        Feed-forward force ``feedforward_gain * m_exp * a_plan``.
    maneuver_intercept, maneuver_m1_slope, maneuver_m2_slope : float, default 2.3, -0.6, -1.0
        Latent maneuverability ``intercept + m1_slope (m1_eff - 0.5) + m2_slope (m2 -
        0.03) / 0.03`` (Table 2's pattern), m1_eff the mean m1 while moving.
    maneuver_noise_sd, maneuver_bias_sd : float, default 0.45, 0.25
        Trial noise and per-subject leniency on the latent score.
    performance_force_weight, performance_accel_weight : float, default 1.5, 1.5
        7-point latent ``bias + w_f ln(PLF_ref / PLF) + w_a ln(a_ref / a)``, the
        reference being the same subject's trial under ``ConstantMass(final)``.
    performance_criterion_bias : tuple of float, default (0.0, 0.0, 0.3, 0.3, 0.0, 0.0)
        Bias per criterion, in ``PERFORMANCE_CRITERIA`` order.
    performance_noise_sd, performance_bias_sd : float, default 0.5, 0.3
        Trial noise and per-subject leniency.
    perceived_fraction : float, default 0.1767
        Perceived weight / m2 (0.052 N / 0.2943 N, Fig. 8).
    weber_fraction : float, default 0.10
        Relative SD of a trial's perceived weight (Weber's law).
    perceived_bias_log_sd : float, default 0.08
        Per-subject log-normal bias of the perceived weight.
    same_band : float, default 0.10
        "same" when perceived and reference differ by less than this fraction of the
        reference (with ``allow_same``).
    """

    expected_density: float = 600.0
    reference_box: str = "medium"
    reach_distance_mean: float = 0.134
    reach_distance_sd: float = 0.006
    reach_distance_min: float = 0.10
    reach_distance_max: float = 0.16
    vigor_exponent: float = 0.5
    reach_duration_min: float = 1.7
    reach_duration_max: float = 2.0
    onset_min: float = 0.3
    onset_max: float = 0.6
    hold_min: float = 1.0
    hold_max: float = 2.0
    release_ramp: float = 0.1
    stiffness_median: float = 250.0
    stiffness_log_sd: float = 0.2
    damping_median: float = 12.0
    damping_log_sd: float = 0.2
    feedforward_gain: float = 1.0
    maneuver_intercept: float = 2.3
    maneuver_m1_slope: float = -0.6
    maneuver_m2_slope: float = -1.0
    maneuver_noise_sd: float = 0.45
    maneuver_bias_sd: float = 0.25
    performance_force_weight: float = 1.5
    performance_accel_weight: float = 1.5
    performance_criterion_bias: tuple = (0.0, 0.0, 0.3, 0.3, 0.0, 0.0)
    performance_noise_sd: float = 0.5
    performance_bias_sd: float = 0.3
    perceived_fraction: float = 0.052 / 0.2943
    weber_fraction: float = 0.10
    perceived_bias_log_sd: float = 0.08
    same_band: float = 0.10

    def __post_init__(self) -> None:
        if self.reference_box not in BOXES:
            raise ValueError(f"reference_box must be one of {sorted(BOXES)}")
        if not self.reach_distance_min < self.reach_distance_max:
            raise ValueError("reach_distance_min must be < reach_distance_max")
        if not 0 < self.reach_duration_min <= self.reach_duration_max:
            raise ValueError("reach_duration_min must be > 0 and <= reach_duration_max")
        if len(self.performance_criterion_bias) != len(PERFORMANCE_CRITERIA):
            raise ValueError("performance_criterion_bias must have one value per criterion")
        for f in ("expected_density", "stiffness_median", "damping_median", "perceived_fraction"):
            if not getattr(self, f) > 0:
                raise ValueError(f"{f} must be > 0")

    def expected_weight(self, box: Box) -> float:
        """Visually expected weight of a box, kg.

        Parameters
        ----------
        box : Box
            The box.

        Returns
        -------
        float
            ``expected_density * volume``.
        """
        return self.expected_density * box.volume_m3


#: The cohort calibrated against Tables 3-4 (docs/sim_backend.md).
DEFAULT_COHORT = Cohort()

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
        from .metrics import trial_metrics
        from .simulate import simulate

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
