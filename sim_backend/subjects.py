"""Virtual subjects: the closed-loop virtual operator and its answers to the lab's instruments.

A `VirtualSubject` is one person drawn from a `Cohort`: its reach, hand impedance and
vigor (the motor model is :mod:`sim_backend.operator_model`, described with its sources
in docs/sim_backend.md, "The virtual operator"), and its rating and perception biases.
The same seed is the same person for every box.
"""

from __future__ import annotations

import math

import numpy as np

from . import kernel
from .boxes import BOXES, Box
from .cohort import DEFAULT_COHORT, PERFORMANCE_CRITERIA, Cohort
from .metrics import trial_metrics
from .observer import PsychometricObserver
from .params import AssistParams, ConstantMass, ExponentialMass, MassLaw
from .results import SimResult
from .simulate import simulate

__all__ = ["VirtualSubject", "Operator", "default_cohort_subjects", "trial_effort_and_difficulty"]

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
    "expected_inertia",
    "difficulty_weight",
    "preferred_m2",
    "tremor_force",
    "tremor_frequency",
)
_DERIVED = ("reach_distance", "release_ramp")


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


def trial_effort_and_difficulty(result: SimResult, params: AssistParams) -> tuple[float, float]:
    """What the maneuverability rating weighs: the trial's effort and its control difficulty.

    Effort is the peak inertial force: the peak load force beyond the resistance,
    ``PLF - mu m2 g`` (the force spent accelerating the box, which m1 sets; the chapter
    finds m1 raises the load force but not the perceived weight). Difficulty is the mean
    of ``|f| / m1`` while the box moves (``|v|`` above 5 % of its peak): the acceleration
    the hand's force, and so its force noise, gives the box (signal-dependent noise grows
    with the force: Harris & Wolpert 1998) -- high for a light inertia pushed against a
    large resistance, where it is about ``mu m2 g / m1``.

    Parameters
    ----------
    result : SimResult
        The trial (``force``, ``v``, ``m1`` are used).
    params : AssistParams
        Its rig parameters (the resistance ``mu m2 g``).

    Returns
    -------
    tuple of float
        ``(effort N, difficulty m/s^2)``; difficulty 0 if the box never moved.
    """
    f = np.abs(np.asarray(result.force, dtype=np.float64))
    v = np.abs(np.asarray(result.v, dtype=np.float64))
    effort = max(0.0, float(f.max()) - params.resistance) if f.size else 0.0
    peak = float(v.max()) if v.size else 0.0
    if not peak > 0:
        return effort, 0.0
    moving = v > 0.05 * peak
    return effort, float(np.mean(f[moving] / np.asarray(result.m1, dtype=np.float64)[moving]))


class Operator:
    """One trial of a virtual subject's hand, sample by sample (a simulated rig's force source).

    The same numbers as the compiled closed loop of :func:`sim_backend.simulate`.

    Parameters
    ----------
    subject : VirtualSubject
        Whose hand.
    dt : float
        Sample period, s.
    """

    def __init__(self, subject: VirtualSubject, dt: float):
        self.subject = subject
        self.dt = float(dt)
        self.reset()

    def reset(self) -> None:
        """Start a new trial: no contact yet, phase 0.

        Returns
        -------
        None
        """
        self.state = kernel.operator_start(self.subject.vector(), self.dt)

    def force(self, t: float, x: float, v: float, m1_prev: float) -> float:
        """The hand's force at a sample; call once per sample, in order.

        Parameters
        ----------
        t : float
            Sample time, s.
        x, v : float
            Slider position (m) and velocity (m/s) at the sample.
        m1_prev : float
            Inertia m1 of the previous sample, kg (what the hand feels).

        Returns
        -------
        float
            Load force, N.
        """
        return kernel.subject_force(
            self.subject.vector(), self.state, float(t), self.dt, float(x), float(v), float(m1_prev)
        )


class VirtualSubject:
    """A closed-loop virtual operator drawn from a cohort.

    Parameters
    ----------
    seed : int
        Subject seed: draws the subject's reach, impedance, vigor and rating biases (the
        same seed is the same person for every box).
    box : {"large", "medium", "small"} or Box, default "medium"
        Box pushed in the trial.
    cohort : Cohort, optional
        Population parameters; default :data:`DEFAULT_COHORT`.
    **overrides : float
        Replace drawn or derived values: ``reach_distance``, ``reach_duration``,
        ``onset``, ``hold``, ``stiffness``, ``damping``, ``expected_inertia``,
        ``release_ramp``, ``maneuver_bias``, ``difficulty_weight``,
        ``performance_bias``, ``perceived_bias``, ``preferred_m2``, ``tremor_force``,
        ``tremor_frequency``.

    Attributes
    ----------
    parameters : dict
        The subject's values (drawn, derived, overridden).
    expected_weight : float
        The box's visually expected weight, kg.

    Examples
    --------
    >>> vs = VirtualSubject(3, box="large")
    >>> round(vs.pse_kg(AssistParams(m2=0.03)) * 9.81, 3)  # perceived weight at the PSE, N
    0.055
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
            "expected_inertia": c.expected_inertia_median * math.exp(c.expected_inertia_log_sd * rng.standard_normal()),
            "difficulty_weight": c.maneuver_difficulty_weight
            * math.exp(c.maneuver_difficulty_log_sd * rng.standard_normal()),
            # drawn after the rest, so the draws before them are those of a cohort without them
            "preferred_m2": c.preferred_m2_median * math.exp(c.preferred_m2_log_sd * rng.standard_normal()),
            "tremor_force": c.tremor_force_median * math.exp(c.tremor_force_log_sd * rng.standard_normal()),
            "tremor_frequency": rng.uniform(c.tremor_frequency_min, c.tremor_frequency_max),
        }
        drawn.update({k: float(v) for k, v in overrides.items() if k in _DRAWN})
        m_exp = c.expected_weight(box)
        m_ref = c.expected_weight(BOXES[c.reference_box])
        distance = drawn["reach_distance_base"] * (m_exp / m_ref) ** c.size_exponent
        derived = {
            "reach_distance": float(np.clip(distance, c.reach_distance_min, c.reach_distance_max)),
            "release_ramp": c.release_ramp,
        }
        derived.update({k: float(v) for k, v in overrides.items() if k in _DERIVED})
        self.parameters: dict[str, float] = {k: float(v) for k, v in {**drawn, **derived}.items()}
        self.expected_weight = m_exp
        p = self.parameters
        for name in ("reach_duration", "stiffness", "expected_inertia", "preferred_m2", "tremor_frequency"):
            if not p[name] > 0:
                raise ValueError(f"{name} must be > 0")
        if not p["release_ramp"] >= 0:
            raise ValueError("release_ramp must be >= 0")
        if not p["tremor_force"] >= 0:
            raise ValueError("tremor_force must be >= 0")
        self._vector = np.array(
            [
                p["onset"],
                1.0 / p["reach_duration"],
                p["reach_distance"],
                p["stiffness"],
                p["damping"],
                p["hold"],
                p["release_ramp"],
                p["expected_inertia"],
                c.vigor_exponent,
                c.percept_tau,
                c.resistance_feedforward,
                1.0 / c.feedforward_speed,
            ],
            dtype=np.float64,
        )
        self._vector.setflags(write=False)
        # the subject's own reference trials for rate_performance (deterministic)
        self._references: dict = {}

    def __repr__(self) -> str:
        return f"VirtualSubject(seed={self.seed}, box={self.box.name!r})"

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

    def operator(self, dt: float = 1e-3) -> Operator:
        """This subject's hand for one trial, sample by sample (for a simulated rig).

        Parameters
        ----------
        dt : float, default 1e-3
            Sample period, s.

        Returns
        -------
        Operator
            A fresh operator state.
        """
        return Operator(self, dt)

    # ----------------------------------------------------------------- instruments

    def maneuverability_latent(self, result: SimResult, params: AssistParams) -> float:
        """This subject's noise-free maneuverability for a trial: the objective its ratings follow.

        ``maneuver_intercept + bias - maneuver_effort_weight * effort - w_d *
        difficulty - maneuver_slowness_weight * slowness`` with the subject's own
        difficulty weight ``w_d`` (`trial_effort_and_difficulty`); slowness is how much
        longer than its own the reach is, by the vigor law (0 while the felt inertia is
        within the expected one); and ``maneuver_light_weight * ln(preferred_m2 /
        m2) ** 2`` for an m2 below the subject's preferred one; and
        `jitter_cost`, the box's shaking from the hand's tremor (at the trial's last m1). Effort grows with m1; difficulty and jitter fall with it;
        difficulty grows with m2 and jitter falls with it: each subject has an optimal
        inertia for a given m2, and an optimal m2 of its own (docs/sim_backend.md,
        "Ratings and perceived weight").

        Parameters
        ----------
        result : SimResult
            The trial.
        params : AssistParams
            Its rig parameters.

        Returns
        -------
        float
            Latent score on the 5-point scale's units (before noise, rounding,
            clipping); -inf for a faulted run.
        """
        if result.fault is not None:
            return -math.inf
        c = self.cohort
        effort, difficulty = trial_effort_and_difficulty(result, params)
        return (
            c.maneuver_intercept
            + self.parameters["maneuver_bias"]
            - c.maneuver_effort_weight * effort
            - self.parameters["difficulty_weight"] * difficulty
            - c.maneuver_slowness_weight * self._slowness(result)
            - c.maneuver_light_weight * max(0.0, math.log(self.parameters["preferred_m2"] / params.m2)) ** 2
            - self.jitter_cost(params, float(result.m1[-1]))
        )

    def jitter(self, params: AssistParams, m1: float) -> tuple[float, float]:
        """The box's jitter from the hand's tremor, at the target and during the reach, m/s^2.

        The hand's physiological tremor is a force of amplitude ``tremor_force`` at
        ``tremor_frequency`` (omega). The box, of inertia m1, is held by the hand's
        impedance (the operator model's stiffness K and damping B), so a tremor force
        ``e`` shakes it with an acceleration amplitude ``e omega^2 / |K - m1 omega^2 +
        i B omega|``: large for a light box, the more so for a stiff hand (whose
        resonance ``sqrt(K / m1)`` nears the tremor band as m1 falls). At the target the
        box is at rest and the resistance absorbs up to ``mu m2 g`` of the tremor (``e =
        max(0, tremor_force - mu m2 g)``); during the reach it slides and the whole
        tremor shakes it (``e = tremor_force``).

        Parameters
        ----------
        params : AssistParams
            The rig parameters (the resistance ``mu m2 g``).
        m1 : float
            The inertia, kg.

        Returns
        -------
        tuple of float
            ``(at the target, during the reach)``, acceleration amplitudes, m/s^2 (>= 0).
        """
        p = self.parameters
        w = 2.0 * math.pi * p["tremor_frequency"]
        gain = w * w / math.hypot(p["stiffness"] - m1 * w * w, p["damping"] * w)
        return max(0.0, p["tremor_force"] - params.resistance) * gain, p["tremor_force"] * gain

    def jitter_cost(self, params: AssistParams, m1: float) -> float:
        """What the box's tremor jitter costs the maneuverability rating, points.

        ``maneuver_jitter_weight * (at_target + max(0, during_reach -
        jitter_threshold))`` (`jitter`): a box that shakes where it should rest is
        noticed at once; during the reach the box's own acceleration masks a jitter below
        ``jitter_threshold``.

        Parameters
        ----------
        params : AssistParams
            The rig parameters.
        m1 : float
            The inertia, kg.

        Returns
        -------
        float
            >= 0; 0 for a box heavy and resistant enough.
        """
        c = self.cohort
        at_target, during_reach = self.jitter(params, m1)
        return c.maneuver_jitter_weight * (at_target + max(0.0, during_reach - c.jitter_threshold))

    def _slowness(self, result: SimResult) -> float:
        # how much longer than its own the reach is, by the vigor law: the mean over the
        # moving samples of (m1 / expected inertia) ** vigor_exponent - 1 where positive
        m1 = np.asarray(result.m1, dtype=np.float64)
        v = np.abs(np.asarray(result.v, dtype=np.float64))
        peak = float(v.max()) if v.size else 0.0
        if not peak > 0:
            return 0.0
        ratio = m1[v > 0.05 * peak] / self.parameters["expected_inertia"]
        return float(np.mean(np.maximum(ratio**self.cohort.vigor_exponent - 1.0, 0.0)))

    def assist_objective(self, params: AssistParams, law: MassLaw, duration: float = 5.0) -> float:
        """The true objective of an assist setting for this subject (for assist optimization).

        Simulates the subject's trial under ``(params, law)`` and returns its
        `maneuverability_latent`: deterministic, the quantity the subject's noisy
        ratings of that setting scatter around (before rounding and clipping).

        Parameters
        ----------
        params : AssistParams
            Rig parameters (m2 among them).
        law : ConstantMass or ExponentialMass
            Mass law (m1).
        duration : float, default 5.0
            Trial length, s.

        Returns
        -------
        float
            Latent maneuverability; -inf for a faulted run.
        """
        res = simulate(params, law, self, duration)
        if res.fault is not None:
            return -math.inf
        return self.maneuverability_latent(res, params)

    def rate_maneuverability(self, result, params: AssistParams, law: MassLaw, *, rng) -> int:
        """Rate the trial's maneuverability on the 5-point scale (+2 very easy .. -2 very uneasy).

        `maneuverability_latent` plus a trial noise (SD ``maneuver_noise_sd``), rounded
        and clipped. A faulted run rates -2.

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
        noise = rng.standard_normal()
        if result.fault is not None:
            return -2
        latent = self.maneuverability_latent(result, params) + self.cohort.maneuver_noise_sd * noise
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
        noise = rng.standard_normal()
        if result.fault is not None:
            return -3
        latent = self.performance_latent(result, params, law, PERFORMANCE_CRITERIA[idx])
        return int(np.clip(np.rint(latent + self.cohort.performance_noise_sd * noise), -3, 3))

    def performance_latent(self, result, params: AssistParams, law: MassLaw, criterion: str) -> float:
        """This subject's noise-free 7-point rating of a trial on one criterion (`rate_performance`).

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

        Returns
        -------
        float
            Latent score (before noise, rounding, clipping); -inf for a faulted run.
        """
        idx = _criterion_index(criterion)
        if result.fault is not None:
            return -math.inf
        c = self.cohort
        final = law.final if isinstance(law, ExponentialMass) else law.m1
        duration = float(result.t[-1] - result.t[0]) if len(result.t) > 1 else 5.0
        key = (params, float(final), duration)
        ref = self._references.get(key)
        if ref is None:
            ref = self._references[key] = trial_metrics(simulate(params, ConstantMass(final), self, duration))
        met = trial_metrics(result)
        tiny = 1e-12
        return (
            c.performance_criterion_bias[idx]
            + c.performance_force_weight * math.log((ref.peak_load_force + tiny) / (met.peak_load_force + tiny))
            + c.performance_accel_weight * math.log((ref.peak_acceleration + tiny) / (met.peak_acceleration + tiny))
            + self.parameters["performance_bias"]
        )

    def pse_kg(self, params: AssistParams) -> float:
        """This subject's point of subjective equality for the box's weight, kg.

        The reference weight it judges heavier than the box half the time:
        ``perceived_fraction * m2 * perceived_bias`` (the median of its perceived
        weight; the chapter's mean is 0.052 N at m2 = 0.03 kg, about 18 % of m2 g).
        A psychometric observer can take it, with `jnd_kg`, as the subject's truth.

        Parameters
        ----------
        params : AssistParams
            Rig parameters (m2 is used).

        Returns
        -------
        float
            PSE, kg.
        """
        return float(self.cohort.perceived_fraction * params.m2 * self.parameters["perceived_bias"])

    def jnd_kg(self, params: AssistParams) -> float:
        """This subject's just-noticeable difference at the PSE (75 % point), kg.

        The perceived weight is log-normal around the PSE with log-SD ``weber_fraction``:
        ``JND = PSE * (exp(0.6745 * weber_fraction) - 1)``.

        Parameters
        ----------
        params : AssistParams
            Rig parameters (m2 is used).

        Returns
        -------
        float
            JND, kg.
        """
        return self.pse_kg(params) * math.expm1(0.6744897501960817 * self.cohort.weber_fraction)

    def comparison_observer(
        self, params: AssistParams, *, rendered: bool, seed: int, pse_scale: float = 1.0
    ) -> PsychometricObserver:
        """This subject as a psychometric observer of an adaptive comparison with the box.

        Against reference weights the PSE is `pse_kg` and the JND `jnd_kg`. Against a
        rendered comparison the level is the comparison's m2, so the PSE is the m2 whose
        perceived weight equals the standard's (the perceived weight is proportional to
        m2: the standard's own m2, for every subject), the JND scaled alike. Lapse rate
        and order bias are the observer's defaults (0.02, 0).

        Parameters
        ----------
        params : AssistParams
            The standard's rig parameters (m2 is used).
        rendered : bool
            Rendered comparisons (else reference weights).
        seed : int
            The observer's seed.
        pse_scale : float, default 1.0
            A factor on the PSE and JND: an assumed effect for a power analysis (1 in a
            dry run).

        Returns
        -------
        PsychometricObserver
        """
        pse, jnd = self.pse_kg(params), self.jnd_kg(params)
        if rendered:
            per_kg = self.pse_kg(AssistParams(m2=1.0))  # perceived kg per kg of m2
            pse, jnd = pse / per_kg, jnd / per_kg
        return PsychometricObserver(pse=pse * pse_scale, jnd=jnd * pse_scale, seed=seed)

    def perceived_weight_kg(self, params: AssistParams, *, rng) -> float:
        """One trial's perceived weight of the box, kg: the `pse_kg` with Weber noise.

        Log-normal trial noise (relative SD ``weber_fraction``) around the subject's PSE;
        the box's size has no effect (the chapter's Fig. 8, F(2,18) < 1).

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
        return float(self.pse_kg(params) * math.exp(self.cohort.weber_fraction * rng.standard_normal()))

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
