"""Ready-made protocols: the chapter's two experiments (Rahman & Ikeura 2011) and an adaptive follow-up."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

from app.protocols.errors import UnknownPreset
from app.protocols.schema import Protocol

__all__ = ["Preset", "PRESETS", "get_preset", "CHAPTER_BOXES", "CHAPTER_REFERENCES_KG"]

#: The three boxes of the chapter, cm.
CHAPTER_BOXES: tuple[dict[str, object], ...] = (
    {"name": "large", "length_cm": 16.0, "width_cm": 6.0, "height_cm": 5.0},
    {"name": "medium", "length_cm": 12.0, "width_cm": 6.0, "height_cm": 5.0},
    {"name": "small", "length_cm": 8.6, "width_cm": 6.0, "height_cm": 5.0},
)

#: Reference weights 0.10, 0.09, … 0.01 kg, presented in descending order.
CHAPTER_REFERENCES_KG: tuple[float, ...] = tuple(round(0.01 * k, 2) for k in range(10, 0, -1))


class Preset(NamedTuple):
    """A named protocol: ``(title, description, factory)``; ``factory(seed=0)``."""

    title: str
    description: str
    factory: Callable[..., Protocol]


_EXP1_TITLE = "Rahman 2011, Experiment 1: mass sets × box sizes"
_EXP1_DESCRIPTION = (
    "12 constant mass sets, m1 in {0.5, 1.0, 1.5, 2.0} kg × m2 in {0.03, 0.06, 0.09} kg, "
    "× 3 boxes (large 16×6×5, medium 12×6×5, small 8.6×6×5 cm) = 36 trials, once each, "
    "in random order. After each trial: maneuverability on the 5-point scale, then the "
    "perceived weight against references 0.10 … 0.01 kg presented in descending order."
)
_EXP2_TITLE = "Rahman 2011, Experiment 2: exponential m1 (novel control)"
_EXP2_DESCRIPTION = (
    "m1 = 6·exp(−6t) + 0.5 kg (1.a) and + 1.0 kg (2.a) once |vc| > 0.01 m/s, m2 = 0.03 kg, "
    "× 3 boxes = 6 trials in random order. After each trial: the 7-point rating on motion, "
    "mobility, stability, safety, naturalness and ease of use, then the perceived weight "
    "against references 0.10 … 0.01 kg presented in descending order."
)


def rahman2011_exp1(seed: int = 0) -> Protocol:
    """Experiment 1 of the chapter (36 conditions).

    Parameters
    ----------
    seed : int
        The experiment seed (``order.seed``).

    Returns
    -------
    Protocol
    """
    return Protocol.model_validate(
        {
            "title": _EXP1_TITLE,
            "description": _EXP1_DESCRIPTION,
            "mass_conditions": [
                {"kind": "constant", "m1": m1, "m2": m2} for m1 in (0.5, 1.0, 1.5, 2.0) for m2 in (0.03, 0.06, 0.09)
            ],
            "box_sizes": list(CHAPTER_BOXES),
            "repetitions": 1,
            "trial_duration_s": 5.0,
            "instruments": {
                "maneuverability": True,
                "weight_estimation": {"method": "descending_series", "references_kg": list(CHAPTER_REFERENCES_KG)},
            },
            "order": {"method": "random", "seed": seed},
        }
    )


def rahman2011_exp2(seed: int = 0) -> Protocol:
    """Experiment 2 of the chapter (6 conditions).

    Parameters
    ----------
    seed : int
        The experiment seed (``order.seed``).

    Returns
    -------
    Protocol
    """
    laws = [
        {
            "kind": "exponential",
            "label": label,
            "final": final,
            "amplitude": 6.0,
            "rate": 6.0,
            "threshold": 0.01,
            "m2": 0.03,
        }
        for label, final in (("1.a", 0.5), ("2.a", 1.0))
    ]
    return Protocol.model_validate(
        {
            "title": _EXP2_TITLE,
            "description": _EXP2_DESCRIPTION,
            "mass_conditions": laws,
            "box_sizes": list(CHAPTER_BOXES),
            "repetitions": 1,
            "trial_duration_s": 5.0,
            "instruments": {
                "performance": {},
                "weight_estimation": {"method": "descending_series", "references_kg": list(CHAPTER_REFERENCES_KG)},
            },
            "order": {"method": "random", "seed": seed},
        }
    )


_JND_TITLE = "Perceived weight of the power-assisted box: interleaved 25 % / 75 % staircases"
_JND_DESCRIPTION = (
    "The chapter's best mass sets (m1, m2) = (0.5, 0.03) and (1.0, 0.03) kg × 3 boxes = 6 conditions. "
    "Each trial renders two lifts of the same box in an order drawn from the seed: the standard (the "
    "condition's masses) and a comparison with m1 = 0.5 kg and m2 = the level (0.001-0.1 kg); the subject "
    "says which lift felt heavier. Per condition two weighted up-down staircases on a log scale, "
    "randomly interleaved: p25 (step up 0.1, step down 0.3, starting at 0.045 kg) converges where the "
    "comparison feels heavier 25 % of the time, p75 (step up 0.3, step down 0.1, starting at 0.02 kg) "
    "at 75 %; steps halve after 4 reversals; each track stops after 12 reversals (or 50 trials) and "
    "its threshold is the geometric mean of its last 8 reversals. PSE = the mean of the two "
    "thresholds, JND = half their distance. Conditions are interleaved at random."
)

#: Both tracks of the preset share these steps (natural-log units): the large step is in
#: the direction that leaves the target, so 3:1 and 1:3 give 75 % and 25 % (Kaernbach 1991).
_JND_BIG, _JND_SMALL = 0.3, 0.1


def weight_jnd_staircase(seed: int = 0) -> Protocol:
    """The perceived weight of the chapter's best mass sets with interleaved 25/75 % staircases.

    Parameters
    ----------
    seed : int
        The experiment seed (``order.seed``).

    Returns
    -------
    Protocol
        6 conditions × (2 tracks × 50 trials) = 600 slots; a run stops after 12
        reversals of each track, about 54 trials per condition (see docs/protocols.md).
    """

    def track(name: str, start: float, up: float, down: float) -> dict[str, object]:
        return {
            "name": name,
            "start_kg": start,
            "step_up": up,
            "step_down": down,
            "step_changes": [{"reversals": 4, "factor": 0.5}],
            "max_trials": 50,
            "max_reversals": 12,
            "threshold_reversals": 8,
        }

    return Protocol.model_validate(
        {
            "title": _JND_TITLE,
            "description": _JND_DESCRIPTION,
            "mass_conditions": [{"kind": "constant", "m1": m1, "m2": 0.03} for m1 in (0.5, 1.0)],
            "box_sizes": list(CHAPTER_BOXES),
            "repetitions": 1,
            "trial_duration_s": 5.0,
            "instruments": {
                "staircase": {
                    "comparison": {"kind": "rendered", "min_kg": 0.001, "max_kg": 0.1, "m1": 0.5},
                    "scale": "log",
                    "tracks": [
                        track("p25", 0.045, _JND_SMALL, _JND_BIG),
                        track("p75", 0.02, _JND_BIG, _JND_SMALL),
                    ],
                }
            },
            "order": {"method": "random", "seed": seed},
        }
    )


_OPT_TITLE = "Each subject's best constant mass set: Bayesian optimization of (m1, m2)"
_OPT_DESCRIPTION = (
    "Per box size (large, medium, small, in random order), 20 trials search m1 in 0.3-2.4 kg and m2 in "
    "0.01-0.08 kg: 5 space-filling settings, then each next setting where a Gaussian-process model of the "
    "subject's objective expects the most improvement. The objective weighs equally the maneuverability "
    "rating (5-point, asked after each trial), the trial's peak load force and its peak acceleration. "
    "Then a blinded confirmation block: 3 trials of the recommended setting and 3 of the chapter's best "
    "fixed set (m1, m2) = (1.0, 0.03) kg, in random order. 3 × 26 = 78 trials."
)


def rahman2011_optimize(seed: int = 0) -> Protocol:
    """Human-in-the-loop optimization of the constant mass set per subject and box size.

    Parameters
    ----------
    seed : int
        The experiment seed (``order.seed``).

    Returns
    -------
    Protocol
        3 box sizes × (20 search + 2 × 3 confirmation trials) = 78 slots.
    """
    return Protocol.model_validate(
        {
            "title": _OPT_TITLE,
            "description": _OPT_DESCRIPTION,
            "mass_conditions": [
                {"kind": "constant", "m1": 1.0, "m2": 0.03},
                {"kind": "constant", "m1": 0.5, "m2": 0.03},
            ],
            "box_sizes": list(CHAPTER_BOXES),
            "repetitions": 1,
            "trial_duration_s": 5.0,
            "instruments": {"maneuverability": True},
            "optimize": {
                "law": "constant",
                "m1_kg": [0.3, 2.4],
                "m2_kg": [0.01, 0.08],
                "budget": 20,
                "initial": 5,
                # the rating alone tops out over the chapter's best region (Table 2: +2.00, SD 0
                # at two sets), so the two peak costs the chapter's control law lowers order it
                "objective": {"maneuverability": 1.0, "peak_load_force": 1.0, "peak_acceleration": 1.0},
                "confirmation": {"repetitions": 3},
            },
            "order": {"method": "random", "seed": seed},
        }
    )


PRESETS: dict[str, Preset] = {
    "rahman2011-exp1": Preset(_EXP1_TITLE, _EXP1_DESCRIPTION, rahman2011_exp1),
    "rahman2011-exp2": Preset(_EXP2_TITLE, _EXP2_DESCRIPTION, rahman2011_exp2),
    "weight-jnd-staircase": Preset(_JND_TITLE, _JND_DESCRIPTION, weight_jnd_staircase),
    "rahman2011-optimize": Preset(_OPT_TITLE, _OPT_DESCRIPTION, rahman2011_optimize),
}


def get_preset(name: str, *, seed: int = 0) -> Protocol:
    """Build the protocol of a preset.

    Parameters
    ----------
    name : str
        A key of :data:`PRESETS`.
    seed : int
        The experiment seed to put in ``order.seed``; a service creating an
        experiment should pass a fresh one (e.g. ``secrets.randbits(63)``) so two
        experiments from one preset do not share their schedules.

    Returns
    -------
    Protocol

    Raises
    ------
    UnknownPreset
        No preset has this name (a ``KeyError``).
    """
    try:
        preset = PRESETS[name]
    except KeyError:
        raise UnknownPreset(name, tuple(PRESETS)) from None
    return preset.factory(seed=seed)
