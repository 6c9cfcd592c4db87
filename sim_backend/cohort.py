"""Population parameters of the virtual subjects (`Cohort`) and the default cohort.

A field is either a value from the literature or the chapter (its source is named in the
docstring), or fitted to the chapter's tables by ``python -m sim_backend.calibrate``;
the fitted defaults live in :mod:`sim_backend.default_cohort`.
"""

from __future__ import annotations

from dataclasses import dataclass

from .boxes import BOXES, Box
from .default_cohort import FITTED

__all__ = ["Cohort", "DEFAULT_COHORT", "PERFORMANCE_CRITERIA", "FITTED_FIELDS"]

PERFORMANCE_CRITERIA = ("motion", "mobility", "stability", "safety", "naturalness", "ease_of_use")

#: Fields the calibration fits (their defaults are its output).
FITTED_FIELDS = tuple(FITTED)


@dataclass(frozen=True)
class Cohort:
    """Parameters of a population of virtual subjects (defaults: the calibrated cohort).

    The operator model these parameters feed is described in docs/sim_backend.md ("The
    virtual operator"); *fitted* marks the fields ``python -m sim_backend.calibrate``
    fits to the chapter's tables.

    Parameters
    ----------
    expected_density : float, default 600.0
        Density the eye assigns to a box, kg/m^3: its expected weight ``m_exp =
        expected_density * volume`` (large 0.288, medium 0.216, small 0.155 kg). Only
        ratios of expected weights enter the model (Gordon et al. 1991: the expected
        weight grows with the object's size).
    reference_box : str, default "medium"
        Box whose expected weight leaves the planned distance unscaled.
    reach_distance_mean : float
        Mean planned distance for the reference box, m (fitted to Table 4's velocities).
    reach_distance_sd : float, default 0.006
        Between-subject SD of the planned distance, m.
    reach_distance_min, reach_distance_max : float, default 0.10, 0.16
        Range the planned distance is clipped to, m (the chapter's push of about 0.1 m
        across A-B, 0.12 m).
    size_exponent : float, default 0.5
        The planned distance grows as ``(m_exp / m_exp(reference)) ** size_exponent``:
        the reach is scaled to the weight the eye expects, so a larger box of the same
        mass is pushed farther and faster (Gordon et al. 1991; Table 4's size effect).
    reach_duration_min, reach_duration_max : float, default 1.7, 2.0
        Uniform range of the reach duration T at the operator's own pace, s.
    onset_min, onset_max : float, default 0.3, 0.6
        Uniform range of the reach onset, s.
    hold_min, hold_max : float, default 1.0, 2.0
        Uniform range of the hold after the reach, s (the chapter's 1-2 s).
    release_ramp : float, default 0.1
        The hand's force fades to zero over this time at the release (raised cosine), s.
    stiffness_median : float
        Median hand stiffness K around the plan, N/m (fitted; the arm's endpoint
        stiffness is a few hundred N/m, Mussa-Ivaldi et al. 1985).
    stiffness_log_sd : float
        Between-subject log-SD of K (fitted to the chapter's spread).
    damping_median : float
        Median hand damping B, N s/m (fitted).
    damping_log_sd : float, default 0.2
        Between-subject log-SD of B.
    expected_inertia_median : float
        Median inertia the operator expects, kg (fitted): up to it the operator moves at
        its own pace, above it more slowly.
    expected_inertia_log_sd : float
        Between-subject log-SD of the expected inertia (fitted to the chapter's spread).
    vigor_exponent : float
        Pace ``(expected_inertia / p) ** vigor_exponent`` for a felt inertia p above the
        expected one (fitted; an effort cost quadratic in force with a linear cost of
        time gives 0.5, Shadmehr et al. 2016).
    percept_tau : float
        Lag of the felt inertia behind m1, s (fitted): how long a heavy start keeps the
        operator cautious.
    resistance_feedforward : float
        Resistance the operator's inverse model expects, N (fitted), ramped in with the
        planned velocity.
    feedforward_speed : float
        Planned velocity at which that resistance is fully applied, m/s (fitted).
    maneuver_intercept, maneuver_effort_weight, maneuver_difficulty_weight : float
        Latent maneuverability ``intercept - effort_weight * effort -
        difficulty_weight * difficulty`` (fitted to Table 2); effort the peak load force
        beyond the resistance, N; difficulty the mean of ``|f| / m1`` while the box
        moves, m/s^2 (`sim_backend.subjects.trial_effort_and_difficulty`).
    maneuver_difficulty_log_sd : float
        Between-subject log-SD of the difficulty weight (fitted): each subject's optimal
        m1 differs.
    maneuver_slowness_weight : float, default 2.0
        Cost of a reach slower than the operator's own: ``slowness_weight *
        ((m1 / expected inertia) ** vigor_exponent - 1)`` for an inertia above the
        expected one (assumed: a reach twice as long costs 2 points; no cell of Table 2
        is slowed, so it cannot be fitted there).
    maneuver_noise_sd, maneuver_bias_sd : float
        Trial noise and per-subject leniency on the latent score (fitted).
    maneuver_light_weight : float, default 4.0
        Cost of a resistance below the one the subject prefers:
        ``light_weight * ln(preferred_m2 / m2) ** 2`` for m2 below ``preferred_m2`` (a
        box that resists less than expected is hard to stop where it should; assumed:
        no cell of Table 2 has m2 below 0.03 kg, so it cannot be fitted there).
    preferred_m2_median, preferred_m2_log_sd : float, default 0.02, 0.3
        The preferred m2 across subjects (kg, log-normal).
    maneuver_jitter_weight : float, default 10.0
        Cost of the box's shaking from the hand's tremor, per m/s^2 of its acceleration
        amplitude (`sim_backend.subjects.VirtualSubject.jitter_cost`: at the target, the
        tremor beyond what the resistance absorbs; during the reach, beyond
        ``jitter_threshold``). Assumed: a jitter of 0.1 m/s^2 at the target costs 1
        point. No cell of Table 2 jitters: its m2 >= 0.03 kg resists 0.29 N or more,
        above every subject's tremor, and its m1 >= 0.5 kg keeps the reach's jitter below
        the threshold for the subjects 0-9 the calibration uses.
    jitter_threshold : float, default 0.55
        The reach's jitter that its own acceleration masks, m/s^2 (assumed).
    tremor_force_median, tremor_force_log_sd : float, default 0.2, 0.05
        Amplitude of the hand's physiological tremor force across subjects (N,
        log-normal; assumed).
    tremor_frequency_min, tremor_frequency_max : float, default 8.0, 12.0
        Its frequency across subjects (Hz, uniform: the 8-12 Hz band of physiological
        tremor).
    performance_force_weight, performance_accel_weight : float, default 1.5, 1.5
        7-point latent ``bias + w_f ln(PLF_ref / PLF) + w_a ln(a_ref / a)``, the
        reference being the same subject's trial under ``ConstantMass(final)``.
    performance_criterion_bias : tuple of float, default (0.0, 0.0, 0.3, 0.3, 0.0, 0.0)
        Bias per criterion, in ``PERFORMANCE_CRITERIA`` order.
    performance_noise_sd, performance_bias_sd : float, default 0.5, 0.3
        Trial noise and per-subject leniency.
    perceived_fraction : float, default 0.1767
        Perceived weight / m2 (0.052 N / 0.2943 N, the chapter's Fig. 8).
    weber_fraction : float, default 0.10
        Relative SD of a trial's perceived weight (Weber's law; about 0.1 for haptic
        mass and force).
    perceived_bias_log_sd : float, default 0.08
        Per-subject log-normal bias of the perceived weight.
    same_band : float, default 0.10
        "same" when perceived and reference differ by less than this fraction of the
        reference (with ``allow_same``).
    """

    expected_density: float = 600.0
    reference_box: str = "medium"
    reach_distance_mean: float = FITTED["reach_distance_mean"]
    reach_distance_sd: float = 0.006
    reach_distance_min: float = 0.10
    reach_distance_max: float = 0.16
    size_exponent: float = 0.5
    reach_duration_min: float = 1.7
    reach_duration_max: float = 2.0
    onset_min: float = 0.3
    onset_max: float = 0.6
    hold_min: float = 1.0
    hold_max: float = 2.0
    release_ramp: float = 0.1
    stiffness_median: float = FITTED["stiffness_median"]
    stiffness_log_sd: float = FITTED["stiffness_log_sd"]
    damping_median: float = FITTED["damping_median"]
    damping_log_sd: float = 0.2
    expected_inertia_median: float = FITTED["expected_inertia_median"]
    expected_inertia_log_sd: float = FITTED["expected_inertia_log_sd"]
    vigor_exponent: float = FITTED["vigor_exponent"]
    percept_tau: float = FITTED["percept_tau"]
    resistance_feedforward: float = FITTED["resistance_feedforward"]
    feedforward_speed: float = FITTED["feedforward_speed"]
    maneuver_intercept: float = FITTED["maneuver_intercept"]
    maneuver_effort_weight: float = FITTED["maneuver_effort_weight"]
    maneuver_difficulty_weight: float = FITTED["maneuver_difficulty_weight"]
    maneuver_difficulty_log_sd: float = FITTED["maneuver_difficulty_log_sd"]
    maneuver_slowness_weight: float = 2.0
    maneuver_noise_sd: float = FITTED["maneuver_noise_sd"]
    maneuver_bias_sd: float = FITTED["maneuver_bias_sd"]
    maneuver_light_weight: float = 4.0
    preferred_m2_median: float = 0.02
    preferred_m2_log_sd: float = 0.3
    maneuver_jitter_weight: float = 10.0
    jitter_threshold: float = 0.55
    tremor_force_median: float = 0.2
    tremor_force_log_sd: float = 0.05
    tremor_frequency_min: float = 8.0
    tremor_frequency_max: float = 12.0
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
        for f in (
            "expected_density",
            "stiffness_median",
            "damping_median",
            "perceived_fraction",
            "expected_inertia_median",
            "percept_tau",
            "feedforward_speed",
            "preferred_m2_median",
            "tremor_force_median",
        ):
            if not getattr(self, f) > 0:
                raise ValueError(f"{f} must be > 0")
        for f in (
            "vigor_exponent",
            "resistance_feedforward",
            "maneuver_noise_sd",
            "maneuver_jitter_weight",
            "jitter_threshold",
        ):
            if not getattr(self, f) >= 0:
                raise ValueError(f"{f} must be >= 0")
        if not 0 < self.tremor_frequency_min <= self.tremor_frequency_max:
            raise ValueError("tremor_frequency_min must be > 0 and <= tremor_frequency_max")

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


#: The cohort calibrated against the chapter's tables (docs/sim_backend.md, "Calibration").
DEFAULT_COHORT = Cohort()
