"""Population parameters of the virtual subjects (`Cohort`) and the default cohort."""

from __future__ import annotations

from dataclasses import dataclass

from .boxes import BOXES, Box

__all__ = ["Cohort", "DEFAULT_COHORT", "PERFORMANCE_CRITERIA"]

PERFORMANCE_CRITERIA = ("motion", "mobility", "stability", "safety", "naturalness", "ease_of_use")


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
