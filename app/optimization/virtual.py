"""One optimize trial on a virtual subject, and the subject's true objective of a setting."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from scipy.stats import norm

from app.protocols import OptimizeTrial, Protocol, objective_value
from sim_backend import (
    AssistParams,
    Box,
    ConstantMass,
    ExponentialMass,
    SimResult,
    VirtualSubject,
    simulate,
    trial_metrics,
)

__all__ = ["simulate_setting", "virtual_trial", "expected_rating", "true_objective"]


def _law(masses: Mapping[str, float | str | None]) -> ConstantMass | ExponentialMass:
    if masses["kind"] == "constant":
        return ConstantMass(m1=float(masses["m1"]))
    return ExponentialMass(
        final=float(masses["final"]),
        amplitude=float(masses["amplitude"]),
        rate=float(masses["rate"]),
        threshold=float(masses["threshold"]),
    )


def simulate_setting(
    subject: VirtualSubject, protocol: Protocol, point: Mapping[str, float]
) -> tuple[SimResult, AssistParams, ConstantMass | ExponentialMass]:
    """Simulate the subject's trial under a searched setting.

    Parameters
    ----------
    subject : VirtualSubject
        With the box of the trial.
    protocol : Protocol
        With ``optimize``; its ``rig`` overrides and ``trial_duration_s`` apply.
    point : mapping of str to float
        The searched parameters.

    Returns
    -------
    (result, params, law)
    """
    spec = protocol.optimize
    assert spec is not None
    masses = spec.mass(dict(point)).model_dump(mode="json")
    params = AssistParams(m2=float(masses["m2"]), **protocol.rig.overrides())
    law = _law(masses)
    return simulate(params, law, subject, protocol.trial_duration_s), params, law


def virtual_trial(
    subject: VirtualSubject, protocol: Protocol, point: Mapping[str, float], *, rng: np.random.Generator
) -> OptimizeTrial:
    """The subject's trial of a setting: its noisy answers (as in a dry run) and the metrics.

    Parameters
    ----------
    subject : VirtualSubject
    protocol : Protocol
        With ``optimize``.
    point : mapping of str to float
    rng : numpy.random.Generator
        The trial's randomness.

    Returns
    -------
    OptimizeTrial

    Raises
    ------
    ValueError
        The simulated run faulted (the search space should be renderable).
    """
    result, params, law = simulate_setting(subject, protocol, point)
    if result.fault is not None:
        raise ValueError(f"the setting {dict(point)} faults the simulated rig: {result.fault}")
    answers: list[dict] = []
    if protocol.instruments.maneuverability:
        answers.append({"kind": "maneuverability", "value": subject.rate_maneuverability(result, params, law, rng=rng)})
    if protocol.instruments.performance is not None:
        for criterion in protocol.instruments.performance.criteria:
            value = subject.rate_performance(result, params, law, criterion, rng=rng)
            answers.append({"kind": "performance", "criterion": criterion, "value": value})
    metrics = trial_metrics(result).as_dict()
    return OptimizeTrial(
        point=dict(point), answers=answers, metrics={k: float(v) for k, v in metrics.items() if v is not None}
    )


def expected_rating(latent: float, noise_sd: float, low: int, high: int) -> float:
    """The mean of ``clip(round(latent + noise_sd * z), low, high)`` for a standard normal z.

    Parameters
    ----------
    latent : float
    noise_sd : float
        > 0.
    low, high : int
        The scale's ends.

    Returns
    -------
    float
        ``low + sum over k = low .. high-1 of Phi((latent - k - 0.5) / noise_sd)``.
    """
    if latent == -math.inf:
        return float(low)
    steps = np.arange(low, high) + 0.5
    return float(low + norm.cdf((latent - steps) / noise_sd).sum())


def true_objective(subject: VirtualSubject, protocol: Protocol, box: str, point: Mapping[str, float]) -> float:
    """The subject's noise-free objective of a setting: what its trials' objectives scatter around.

    Each rating is the subject's expected rating (:func:`expected_rating` of its latent
    score and trial noise: a rating tops out at the end of its scale, so the latent
    beyond it is not observable), the metrics those of the deterministic simulated
    trial, combined as :func:`app.protocols.objective_value` combines a trial's.

    Parameters
    ----------
    subject : VirtualSubject
        Any box; the trial uses ``box``.
    protocol : Protocol
        With ``optimize``.
    box : str
        A box size of the protocol.
    point : mapping of str to float

    Returns
    -------
    float
        In [0, 1]; 0 for a setting that faults the rig.
    """
    spec = protocol.optimize
    assert spec is not None
    size = next(b for b in protocol.box_sizes if b.name == box)
    from_box = _with_box(subject, size)
    result, params, law = simulate_setting(from_box, protocol, point)
    if result.fault is not None:
        return 0.0
    c = from_box.cohort
    answers: list[dict] = []
    w = spec.objective
    if w.maneuverability > 0:
        latent = from_box.maneuverability_latent(result, params)
        answers.append({"kind": "maneuverability", "value": expected_rating(latent, c.maneuver_noise_sd, -2, 2)})
    for criterion, weight in w.performance.items():
        if weight > 0:
            latent = from_box.performance_latent(result, params, law, criterion)
            value = expected_rating(latent, c.performance_noise_sd, -3, 3)
            answers.append({"kind": "performance", "criterion": criterion, "value": value})
    return objective_value(spec, answers, trial_metrics(result).as_dict())


def _with_box(subject: VirtualSubject, size) -> VirtualSubject:
    return subject.with_box(Box(size.name, size.length_cm, size.width_cm, size.height_cm))
