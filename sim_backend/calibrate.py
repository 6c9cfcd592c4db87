"""Fit the default virtual cohort to the chapter's tables: ``python -m sim_backend.calibrate``.

The targets are the chapter's published means and SDs (`CHAPTER`, from Rahman & Ikeura
2011, Tables 2-7 and Fig. 8). `cohort_table` runs a cohort through the chapter's
conditions and sets its figures beside the chapter's; `fit_cohort` fits the population
parameters named in :data:`sim_backend.cohort.FITTED_FIELDS` (a seeded differential
evolution for the motor model, then least squares for the rating model), and ``--write``
stores the result in :mod:`sim_backend.default_cohort`, the default cohort.

    python -m sim_backend.calibrate            # the table of the checked-in cohort
    python -m sim_backend.calibrate --fit      # fit, print the table (about 10 minutes)
    python -m sim_backend.calibrate --fit --write
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy import optimize, stats

from .batch import simulate_batch
from .cohort import DEFAULT_COHORT, FITTED_FIELDS, PERFORMANCE_CRITERIA, Cohort
from .params import AssistParams, ConstantMass, ExponentialMass
from .subjects import VirtualSubject, trial_effort_and_difficulty

__all__ = ["CHAPTER", "CohortTable", "cohort_table", "fit_cohort", "format_table", "main"]

BOX_NAMES = ("large", "medium", "small")
FINALS = (0.5, 1.0)
M1_LEVELS = (0.5, 1.0, 1.5, 2.0)
M2_LEVELS = (0.03, 0.06, 0.09)
DURATION = 5.0
N_SUBJECTS = 10

#: The chapter's published means and SDs, keyed as in the tables (docs/sim_backend.md).
CHAPTER: dict[str, Any] = {
    # Table 2: maneuverability (5-point), medium box, (m1, m2) -> (mean, SD)
    "maneuverability": {
        (0.5, 0.03): (2.00, 0.00),
        (1.0, 0.03): (2.00, 0.00),
        (1.5, 0.03): (1.50, 0.55),
        (2.0, 0.03): (1.17, 0.41),
        (0.5, 0.06): (1.00, 0.00),
        (1.0, 0.06): (0.83, 0.41),
        (1.5, 0.06): (0.67, 0.52),
        (2.0, 0.06): (0.33, 1.21),
        (0.5, 0.09): (0.17, 0.75),
        (1.0, 0.09): (1.00, 0.63),
        (1.5, 0.09): (-0.17, 0.98),
        (2.0, 0.09): (-0.17, 0.98),
    },
    # Tables 3/6: PLF (N); 4: peak velocity (m/s); 5/7: peak acceleration (m/s^2);
    # (box, final m1) -> (mean, SD); "constant" = m1 fixed, "novel" = 6 e^(-6t) + final
    "plf_constant": {
        ("large", 0.5): (2.9131, 0.1307),
        ("medium", 0.5): (2.6020, 0.1151),
        ("small", 0.5): (2.4113, 0.1091),
        ("large", 1.0): (2.9764, 0.2009),
        ("medium", 1.0): (2.6554, 0.1552),
        ("small", 1.0): (2.4602, 0.1367),
    },
    "plf_novel": {
        ("large", 0.5): (1.3569, 0.1154),
        ("medium", 0.5): (1.1123, 0.0821),
        ("small", 0.5): (0.9901, 0.0910),
        ("large", 1.0): (1.8646, 0.1707),
        ("medium", 1.0): (1.5761, 0.1071),
        ("small", 1.0): (1.0990, 0.0885),
    },
    "velocity_constant": {
        ("large", 0.5): (0.1497, 0.0149),
        ("medium", 0.5): (0.1345, 0.0157),
        ("small", 0.5): (0.1098, 0.0121),
        ("large", 1.0): (0.1557, 0.0209),
        ("medium", 1.0): (0.1399, 0.0122),
        ("small", 1.0): (0.1176, 0.0119),
    },
    "accel_constant": {
        ("large", 0.5): (0.2309, 0.0901),
        ("medium", 0.5): (0.2282, 0.0721),
        ("small", 0.5): (0.1887, 0.0298),
        ("large", 1.0): (0.2701, 0.0498),
        ("medium", 1.0): (0.2542, 0.0153),
        ("small", 1.0): (0.2134, 0.0525),
    },
    "accel_novel": {
        ("large", 0.5): (0.1234, 0.0403),
        ("medium", 0.5): (0.1038, 0.0233),
        ("small", 0.5): (0.0884, 0.0311),
        ("large", 1.0): (0.1404, 0.0302),
        ("medium", 1.0): (0.1220, 0.0107),
        ("small", 1.0): (0.1008, 0.0164),
    },
    # Fig. 8: perceived weight, N, at m2 = 0.03 kg (m2 g = 0.2943 N)
    "perceived_weight_n": 0.052,
}

# the calibration targets' tolerances (docs/sim_backend.md); the test holds the same bounds
ACCEL_RATIO_TOLERANCE = 0.25
PLF_RATIO_MAX = 1.0
SPEARMAN_MIN = 0.8
WITHIN_SD_MIN = 10


def _ratio(table: str, key) -> float:
    novel, constant = CHAPTER[table.replace("constant", "novel")][key][0], CHAPTER[table][key][0]
    return novel / constant


@dataclass
class CohortTable:
    """A cohort's figures beside the chapter's.

    Parameters
    ----------
    cells : dict
        ``(box, final m1) ->`` dict of the cohort's constant and novel means and SDs
        (``v_c``, ``plf_c``, ``a_c``, ``v_n``, ``plf_n``, ``a_n`` and ``*_sd``), the ratios
        ``a_ratio``, ``plf_ratio`` and the resistance bound ``plf_bound``.
    maneuverability : dict
        ``(m1, m2) -> (mean, SD)`` of the cohort's 5-point ratings (medium box).
    spearman : float
        Spearman's rho between the cohort's 12 mean ratings and Table 2's.
    within_sd : int
        Cells of Table 2 where the cohort's mean (to 2 decimals, as printed) lies
        within the chapter's mean ± SD.
    perceived_weight_n : dict
        Box -> the cohort's mean PSE at m2 = 0.03 kg, N.
    performance : dict
        ``(final m1, criterion) ->`` mean 7-point score of the novel law, small box.
    sd_ratios : dict
        Table -> the cohort's between-subject spread over the chapter's (velocity SD;
        coefficient of variation for PLF and acceleration, whose scale differs; RMS SD
        over Table 2's cells for the ratings).
    n_subjects : int
        Subjects per cell.
    """

    cells: dict
    maneuverability: dict
    spearman: float
    within_sd: int
    perceived_weight_n: dict
    performance: dict
    sd_ratios: dict
    n_subjects: int

    def checks(self) -> dict[str, bool]:
        """Whether each of the calibration's bounds holds.

        Returns
        -------
        dict
            Check name -> pass.
        """
        out = {}
        for key, c in self.cells.items():
            target = _ratio("accel_constant", key)
            out[f"accel ratio {key}"] = abs(c["a_ratio"] / target - 1.0) <= ACCEL_RATIO_TOLERANCE
            out[f"PLF ratio < 1 {key}"] = c["plf_ratio"] < PLF_RATIO_MAX
            mean, sd = CHAPTER["velocity_constant"][key]
            out[f"velocity within 1 SD {key}"] = abs(c["v_c"] - mean) <= sd
        for final in FINALS:
            plf = [self.cells[(b, final)]["plf_c"] for b in BOX_NAMES]
            out[f"PLF large > medium > small (m1 {final})"] = plf[0] > plf[1] > plf[2]
        for b in BOX_NAMES:
            out[f"PLF m1 1.0 >= 0.5 ({b})"] = self.cells[(b, 1.0)]["plf_c"] >= self.cells[(b, 0.5)]["plf_c"]
        out["Table 2 Spearman >= 0.8"] = self.spearman >= SPEARMAN_MIN
        out["Table 2 within 1 SD >= 10/12"] = self.within_sd >= WITHIN_SD_MIN
        pw = np.mean(list(self.perceived_weight_n.values()))
        out["perceived weight within 5 % of 0.052 N"] = abs(pw / CHAPTER["perceived_weight_n"] - 1) <= 0.05
        for name, r in self.sd_ratios.items():
            out[f"between-subject spread 0.5-2x ({name})"] = 0.5 <= r <= 2.0
        out["novel law rated positive (Fig. 12)"] = all(v > 0 for v in self.performance.values())
        return out


def _motor_runs(cohort: Cohort, n: int, first_seed: int = 0) -> dict:
    # Tables 3-7: every box x final m1 under the constant and the novel law
    params = AssistParams(m2=0.03)
    laws, sources, keys = [], [], []
    for box in BOX_NAMES:
        subjects = [VirtualSubject(s, box, cohort) for s in range(first_seed, first_seed + n)]
        for final in FINALS:
            for kind, law in (("c", ConstantMass(final)), ("n", ExponentialMass(final, 6.0, 6.0))):
                laws += [law] * n
                sources += subjects
                keys.append(((box, final), kind))
    m = simulate_batch(params, laws, sources, DURATION).metrics
    out: dict = {}
    for j, (key, kind) in enumerate(keys):
        rows = m[j * n : (j + 1) * n]
        cell = out.setdefault(key, {})
        for name, field in (("v", "peak_velocity"), ("plf", "peak_load_force"), ("a", "peak_acceleration")):
            cell[f"{name}_{kind}"] = float(rows[field].mean())
            cell[f"{name}_{kind}_sd"] = float(rows[field].std(ddof=1))
        cell[f"faults_{kind}"] = int((rows["fault_code"] != 0).sum())
    resistance = params.resistance
    for cell in out.values():
        cell["a_ratio"] = cell["a_n"] / cell["a_c"]
        cell["plf_ratio"] = cell["plf_n"] / cell["plf_c"]
        cell["plf_bound"] = resistance / cell["plf_c"]
    return out


def _rating_features(cohort: Cohort, n: int, first_seed: int = 0) -> dict:
    # Table 2: (effort, difficulty) of each subject's trial in each mass set, medium box
    subjects = [VirtualSubject(s, "medium", cohort) for s in range(first_seed, first_seed + n)]
    params, laws, sources, keys = [], [], [], []
    for m1 in M1_LEVELS:
        for m2 in M2_LEVELS:
            params += [AssistParams(m2=m2)] * n
            laws += [ConstantMass(m1)] * n
            sources += subjects
            keys.append((m1, m2))
    b = simulate_batch(params, laws, sources, DURATION, return_signals=True)
    out = {}
    for j, key in enumerate(keys):
        feats = [trial_effort_and_difficulty(b.signals[j * n + i], params[j * n + i]) for i in range(n)]
        faults = [b.signals[j * n + i].fault is not None for i in range(n)]
        out[key] = (np.array(feats), np.array(faults))
    return out


def _score_distribution(latent: np.ndarray, noise_sd: float) -> np.ndarray:
    # P(score = -2..+2) of clip(round(latent + noise)), one row per subject
    cuts = np.array([-1.5, -0.5, 0.5, 1.5])
    if noise_sd > 0:
        above = stats.norm.cdf((latent[:, None] - cuts[None, :]) / noise_sd)
    else:
        above = (latent[:, None] > cuts[None, :]).astype(float)
    cdf = np.concatenate([np.ones((latent.size, 1)), above, np.zeros((latent.size, 1))], axis=1)
    return cdf[:, :-1] - cdf[:, 1:]


def _maneuverability(cohort: Cohort, features: dict, n: int, first_seed: int = 0) -> dict:
    # mean and SD of the 5-point score over subjects and trial noise (exact mixture)
    subjects = [VirtualSubject(s, "medium", cohort) for s in range(first_seed, first_seed + n)]
    bias = np.array([vs.parameters["maneuver_bias"] for vs in subjects])
    w_d = np.array([vs.parameters["difficulty_weight"] for vs in subjects])
    # slowness: (m1 / expected inertia) ** vigor_exponent - 1 where positive (a constant m1)
    m_exp = np.array([vs.parameters["expected_inertia"] for vs in subjects])
    scores = np.arange(-2, 3)
    out = {}
    for key, (feats, faults) in features.items():
        slow = np.maximum((key[0] / m_exp) ** cohort.vigor_exponent - 1.0, 0.0)
        # the tremor's jitter (0 on Table 2's sets for subjects 0-9; kept so the fit is the rating's)
        jitter = np.array([vs.jitter_cost(AssistParams(m2=key[1]), key[0]) for vs in subjects])
        latent = (
            cohort.maneuver_intercept
            + bias
            - cohort.maneuver_effort_weight * feats[:, 0]
            - w_d * feats[:, 1]
            - cohort.maneuver_slowness_weight * slow
            - jitter
        )
        prob = _score_distribution(latent, cohort.maneuver_noise_sd)
        prob[faults] = np.eye(5)[0]  # a faulted run rates -2
        mix = prob.mean(axis=0)
        mean = float(mix @ scores)
        out[key] = (mean, float(math.sqrt(max(0.0, mix @ scores**2 - mean**2))))
    return out


def _performance(cohort: Cohort, n: int, first_seed: int = 0) -> dict:
    # Fig. 12: the novel law's mean 7-point score per criterion, small box
    out = {}
    params = AssistParams(m2=0.03)
    for final in FINALS:
        law = ExponentialMass(final, 6.0, 6.0)
        subjects = [VirtualSubject(s, "small", cohort) for s in range(first_seed, first_seed + n)]
        b = simulate_batch(params, law, subjects, DURATION, return_signals=True)
        for ci, crit in enumerate(PERFORMANCE_CRITERIA):
            scores = [
                vs.rate_performance(r, params, law, crit, rng=np.random.default_rng([vs.seed, ci, int(final * 10)]))
                for vs, r in zip(subjects, b.signals)
            ]
            out[(final, crit)] = float(np.mean(scores))
    return out


def _sd_ratios(cells: dict, maneuver: dict) -> dict:
    def rms(values):
        return float(math.sqrt(np.mean(np.square(values))))

    out = {}
    keys = list(cells)
    vel = [cells[k]["v_c_sd"] / CHAPTER["velocity_constant"][k][1] for k in keys]
    out["peak velocity SD (Table 4)"] = float(np.exp(np.mean(np.log(vel))))
    for label, kind, table in (
        ("PLF CV, constant (Table 3)", "plf_c", "plf_constant"),
        ("PLF CV, novel (Table 6)", "plf_n", "plf_novel"),
        ("peak acceleration CV, constant (Table 5)", "a_c", "accel_constant"),
        ("peak acceleration CV, novel (Table 7)", "a_n", "accel_novel"),
    ):
        ratios = []
        for k in keys:
            mean, sd = CHAPTER[table][k]
            ratios.append((cells[k][f"{kind}_sd"] / cells[k][kind]) / (sd / mean))
        out[label] = float(np.exp(np.mean(np.log(ratios))))
    if maneuver is not None:
        ours = rms([sd for _, sd in maneuver.values()])
        theirs = rms([sd for _, sd in CHAPTER["maneuverability"].values()])
        out["maneuverability SD, RMS over cells (Table 2)"] = ours / theirs
    return out


def _table2_fit(maneuver: dict) -> tuple[float, int]:
    keys = list(CHAPTER["maneuverability"])
    ours = [maneuver[k][0] for k in keys]
    theirs = [CHAPTER["maneuverability"][k][0] for k in keys]
    rho = float(stats.spearmanr(ours, theirs).statistic)
    within = sum(
        abs(round(maneuver[k][0], 2) - CHAPTER["maneuverability"][k][0]) <= CHAPTER["maneuverability"][k][1] + 1e-9
        for k in keys
    )
    return rho, int(within)


def cohort_table(cohort: Cohort = DEFAULT_COHORT, n_subjects: int = N_SUBJECTS, first_seed: int = 0) -> CohortTable:
    """Run a cohort through the chapter's conditions and set its figures beside the chapter's.

    Deterministic: subjects are seeds ``first_seed .. first_seed + n_subjects - 1``; the
    maneuverability figures are the exact mean and SD over those subjects and the
    rating noise.

    Parameters
    ----------
    cohort : Cohort, default DEFAULT_COHORT
        The population.
    n_subjects : int, default 10
        Subjects per cell (the chapter had 10).
    first_seed : int, default 0
        First subject seed.

    Returns
    -------
    CohortTable
        The figures; ``checks()`` holds them to the calibration's bounds.
    """
    cells = _motor_runs(cohort, n_subjects, first_seed)
    maneuver = _maneuverability(cohort, _rating_features(cohort, n_subjects, first_seed), n_subjects, first_seed)
    rho, within = _table2_fit(maneuver)
    params = AssistParams(m2=0.03)
    perceived = {
        box: float(
            np.mean([VirtualSubject(s, box, cohort).pse_kg(params) for s in range(first_seed, first_seed + n_subjects)])
            * params.g
        )
        for box in BOX_NAMES
    }
    return CohortTable(
        cells=cells,
        maneuverability=maneuver,
        spearman=rho,
        within_sd=within,
        perceived_weight_n=perceived,
        performance=_performance(cohort, n_subjects, first_seed),
        sd_ratios=_sd_ratios(cells, maneuver),
        n_subjects=n_subjects,
    )


def format_table(table: CohortTable) -> str:
    """The side-by-side tables as markdown.

    Parameters
    ----------
    table : CohortTable
        From `cohort_table`.

    Returns
    -------
    str
        Markdown.
    """
    lines = [
        f"Cohort: {table.n_subjects} subjects (seeds 0-{table.n_subjects - 1}), m2 = 0.03 kg, 5 s trials; "
        "chapter: Rahman & Ikeura 2011. Means, SDs in parentheses.",
        "",
        "Novel law (m1 = 6 e^(-6t) + final) against the constant m1 = final:",
        "",
        "| box | final m1 | peak a: cohort const / novel | ratio | chapter ratio | PLF (N): cohort const / novel "
        "| ratio | resistance bound | chapter ratio |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for key in table.cells:
        c = table.cells[key]
        lines.append(
            f"| {key[0]} | {key[1]} | {c['a_c']:.3f} ({c['a_c_sd']:.3f}) / {c['a_n']:.3f} ({c['a_n_sd']:.3f}) "
            f"| {c['a_ratio']:.2f} | {_ratio('accel_constant', key):.2f} "
            f"| {c['plf_c']:.3f} ({c['plf_c_sd']:.3f}) / {c['plf_n']:.3f} ({c['plf_n_sd']:.3f}) "
            f"| {c['plf_ratio']:.2f} | >= {c['plf_bound']:.2f} | {_ratio('plf_constant', key):.2f} |"
        )
    lines += [
        "",
        "Constant law against Tables 3-5:",
        "",
        "| box | m1 | peak v cohort | Table 4 | PLF cohort (N) | Table 3 | peak a cohort | Table 5 |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for key in table.cells:
        c = table.cells[key]
        v, p, a = (CHAPTER[t][key] for t in ("velocity_constant", "plf_constant", "accel_constant"))
        lines.append(
            f"| {key[0]} | {key[1]} | {c['v_c']:.4f} ({c['v_c_sd']:.4f}) | {v[0]:.4f} ({v[1]:.4f}) "
            f"| {c['plf_c']:.3f} ({c['plf_c_sd']:.3f}) | {p[0]:.4f} ({p[1]:.4f}) "
            f"| {c['a_c']:.3f} ({c['a_c_sd']:.3f}) | {a[0]:.4f} ({a[1]:.4f}) |"
        )
    lines += [
        "",
        f"Maneuverability, medium box (Table 2): Spearman rho {table.spearman:.2f}, "
        f"{table.within_sd} of 12 within the chapter's mean +- SD:",
        "",
        "| m1 | m2 | cohort | chapter | within 1 SD |",
        "|---|---|---|---|---|",
    ]
    for key, (mean, sd) in CHAPTER["maneuverability"].items():
        ours = table.maneuverability[key]
        ok = abs(round(ours[0], 2) - mean) <= sd + 1e-9
        lines.append(
            f"| {key[0]} | {key[1]} | {ours[0]:+.2f} ({ours[1]:.2f}) | {mean:+.2f} ({sd:.2f}) | {'yes' if ok else 'no'} |"
        )
    pw = table.perceived_weight_n
    lines += [
        "",
        "Perceived weight at m2 = 0.03 kg (Fig. 8: 0.052 N): "
        + ", ".join(f"{b} {v:.4f} N" for b, v in pw.items())
        + f" ({np.mean(list(pw.values())) / 0.2943:.1%} of m2 g).",
        "",
        "Novel law's mean 7-point scores, small box (Fig. 12: all positive): "
        + "; ".join(
            f"{final}: " + ", ".join(f"{c} {table.performance[(final, c)]:+.1f}" for c in PERFORMANCE_CRITERIA)
            for final in FINALS
        ),
        "",
        "Between-subject spread, cohort / chapter (geometric mean over cells):",
        "",
    ]
    lines += [f"- {name}: {r:.2f}" for name, r in table.sd_ratios.items()]
    failed = [name for name, ok in table.checks().items() if not ok]
    lines += ["", "All bounds hold." if not failed else "Bounds not met: " + "; ".join(failed)]
    return "\n".join(lines)


# --------------------------------------------------------------------------- fitting

# (field, lower, upper, start) of the motor model's fitted population parameters; the
# start values are fixed here, so a fit does not depend on the checked-in one
MOTOR_BOUNDS = (
    ("reach_distance_mean", 0.11, 0.15, 0.134),
    ("stiffness_median", 150.0, 700.0, 300.0),
    ("damping_median", 2.0, 25.0, 8.0),
    ("expected_inertia_median", 1.0, 4.5, 2.5),
    ("expected_inertia_log_sd", 0.0, 0.4, 0.15),
    ("stiffness_log_sd", 0.05, 0.6, 0.2),
    ("vigor_exponent", 0.3, 2.5, 1.0),
    ("percept_tau", 0.2, 3.0, 1.0),
    ("resistance_feedforward", 0.0, 0.3, 0.1),
    ("feedforward_speed", 0.003, 0.05, 0.02),
)
# (field, lower, upper) of the rating model's fitted population parameters; a rater's
# trial-to-trial noise is at least 0.15 points
RATING_BOUNDS = (
    ("maneuver_intercept", -2.0, 10.0, 3.0),
    ("maneuver_effort_weight", 0.0, 8.0, 2.0),
    ("maneuver_difficulty_weight", 0.0, 4.0, 0.5),
    ("maneuver_difficulty_log_sd", 0.0, 1.0, 0.3),
    ("maneuver_noise_sd", 0.15, 1.0, 0.4),
    ("maneuver_bias_sd", 0.0, 0.8, 0.25),
)
RATING_FIELDS = tuple(b[0] for b in RATING_BOUNDS)


def _motor_cost(cells: dict) -> float:
    cost = 0.0
    for key, c in cells.items():
        cost += (math.log(c["a_ratio"] / _ratio("accel_constant", key)) / math.log(1 + ACCEL_RATIO_TOLERANCE)) ** 2
        cost += 400.0 * max(0.0, c["plf_ratio"] - 0.95) ** 2 / 0.05**2
        mean, sd = CHAPTER["velocity_constant"][key]
        cost += ((c["v_c"] - mean) / sd) ** 2
        cost += 100.0 * (c["faults_c"] + c["faults_n"])
    for final in FINALS:
        plf = [cells[(b, final)]["plf_c"] for b in BOX_NAMES]
        cost += 100.0 * (plf[1] >= plf[0]) + 100.0 * (plf[2] >= plf[1])
    # the spreads: free within 0.6-1.6x the chapter's, penalized beyond
    for r in _sd_ratios(cells, None).values():
        cost += (max(0.0, abs(math.log(r)) - math.log(1.6)) / math.log(1.25)) ** 2
    return cost


def _rating_cost(cohort: Cohort, features: dict, n: int) -> float:
    maneuver = _maneuverability(cohort, features, n)
    cost = 0.0
    for key, (mean, sd) in CHAPTER["maneuverability"].items():
        ours = maneuver[key][0]
        if mean == 2.0:
            # at the scale's top every rater gave +2: a latent score anywhere above it
            # reproduces that, so only a shortfall counts (to the printed 2 decimals)
            cost += (max(0.0, 1.9955 - ours) / 0.002) ** 2
        else:
            # inside the chapter's mean +- SD, a mild pull to the mean; beyond, steep
            cost += 0.2 * ((ours - mean) / max(sd, 0.15)) ** 2
            cost += (max(0.0, abs(ours - mean) - 0.95 * sd) / 0.05) ** 2
    # the spread between raters: free within 0.8-1.25x the chapter's (RMS over cells)
    ours = [maneuver[k][1] for k in CHAPTER["maneuverability"]]
    theirs = [sd for _, sd in CHAPTER["maneuverability"].values()]
    ratio = math.sqrt(np.mean(np.square(ours))) / math.sqrt(np.mean(np.square(theirs)))
    cost += (max(0.0, abs(math.log(max(ratio, 1e-6))) - math.log(1.25)) / 0.05) ** 2
    return cost


def fit_cohort(
    start: Cohort = DEFAULT_COHORT,
    *,
    n_subjects: int = N_SUBJECTS,
    seed: int = 0,
    maxiter: int = 30,
    popsize: int = 8,
    ratings_only: bool = False,
    log=print,
) -> tuple[Cohort, dict]:
    """Fit the cohort's population parameters to the chapter's tables.

    First the motor model (`MOTOR_BOUNDS`) against the novel law's acceleration and PLF
    ratios, Table 4's velocities, Table 3's orderings and the chapter's spread; then
    the rating model (`RATING_BOUNDS`) against Table 2's means and spread, given the
    fitted motion, on the exact expected scores. Both by differential evolution, seeded:
    the fit is deterministic.

    Parameters
    ----------
    start : Cohort, default DEFAULT_COHORT
        Values of the fields not fitted (the fit starts from `MOTOR_BOUNDS` and
        `RATING_BOUNDS`, and with ``ratings_only`` keeps ``start``'s motor model).
    n_subjects : int, default 10
        Subjects per cell.
    seed : int, default 0
        Seed of the differential evolution.
    maxiter, popsize : int, default 30, 8
        Differential evolution's generations and population size factor.
    ratings_only : bool, default False
        Keep ``start``'s motor model; fit the rating model only.
    log : callable, default print
        Progress lines.

    Returns
    -------
    tuple
        ``(fitted cohort, provenance dict)``.
    """
    t0 = time.perf_counter()
    if ratings_only:
        return _fit_ratings(start, n_subjects, seed, log, t0, {"motor": "kept from the start cohort"})
    names = [b[0] for b in MOTOR_BOUNDS]

    def motor(x):
        cohort = dataclasses.replace(start, **dict(zip(names, map(float, x))))
        return _motor_cost(_motor_runs(cohort, n_subjects))

    x0 = [b[3] for b in MOTOR_BOUNDS]
    log(f"motor cost at start {motor(x0):.3f}")

    def progress(xk, convergence):
        log(f"  motor cost {motor(xk):.3f} (convergence {convergence:.3f}, {time.perf_counter() - t0:.0f} s)")

    res = optimize.differential_evolution(
        motor,
        [(lo, hi) for _, lo, hi, _ in MOTOR_BOUNDS],
        seed=seed,
        maxiter=maxiter,
        popsize=popsize,
        tol=1e-6,
        polish=False,
        init="sobol",
        x0=x0,
        callback=progress,
        updating="deferred",
        workers=1,
    )
    motor_fit = dict(zip(names, (float(v) for v in res.x)))
    cohort = dataclasses.replace(start, **motor_fit)
    log(f"motor fit: cost {res.fun:.3f} after {res.nfev} evaluations")

    provenance = {
        "seed": seed,
        "motor_cost": round(float(res.fun), 6),
        "motor_evaluations": int(res.nfev),
    }
    return _fit_ratings(cohort, n_subjects, seed, log, t0, provenance)


def _fit_ratings(cohort: Cohort, n_subjects: int, seed: int, log, t0: float, provenance: dict) -> tuple[Cohort, dict]:
    features = _rating_features(cohort, n_subjects)

    def rating(x):
        return _rating_cost(
            dataclasses.replace(cohort, **dict(zip(RATING_FIELDS, map(float, x)))), features, n_subjects
        )

    rres = optimize.differential_evolution(
        rating,
        [(lo, hi) for _, lo, hi, _ in RATING_BOUNDS],
        seed=seed,
        maxiter=200,
        popsize=15,
        tol=1e-9,
        polish=True,
        x0=[start for *_, start in RATING_BOUNDS],
    )
    cohort = dataclasses.replace(cohort, **dict(zip(RATING_FIELDS, (float(v) for v in rres.x))))
    log(f"rating fit: cost {rres.fun:.3f}")
    provenance = {
        "command": "python -m sim_backend.calibrate --fit --write",
        "n_subjects": n_subjects,
        **provenance,
        "rating_cost": round(float(rres.fun), 6),
        "seconds": round(time.perf_counter() - t0, 1),
    }
    return cohort, provenance


def _literal(d: dict) -> str:
    # a dict as ruff formats it (one item a line, trailing commas)
    items = "".join(f"    {json.dumps(k)}: {json.dumps(v)},\n" for k, v in d.items())
    return "{\n" + items + "}"


def _write_default(cohort: Cohort, provenance: dict, path: Path) -> None:
    values = {name: round(float(getattr(cohort, name)), 6) for name in FITTED_FIELDS}
    text = (
        '"""The default cohort\'s fitted population parameters: written by '
        "``python -m sim_backend.calibrate --fit --write``.\n\n"
        'Do not edit by hand; rerun the calibration (docs/sim_backend.md, "Calibration").\n"""\n\n'
        "#: Cohort fields fitted to the chapter's tables (the other fields keep their defaults).\n"
        f"FITTED = {_literal(values)}\n\n"
        "#: How the values above were obtained.\n"
        f"PROVENANCE = {_literal(provenance)}\n"
    )
    path.write_text(text, encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point (see the module docstring).

    Parameters
    ----------
    argv : list of str, optional
        Arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        0 when every bound holds, 1 otherwise.
    """
    ap = argparse.ArgumentParser(prog="python -m sim_backend.calibrate", description=__doc__.splitlines()[0])
    ap.add_argument("--fit", action="store_true", help="fit the population parameters (else: table of the default)")
    ap.add_argument("--write", action="store_true", help="with --fit: store the result as the default cohort")
    ap.add_argument("--seed", type=int, default=0, help="seed of the differential evolution")
    ap.add_argument("--maxiter", type=int, default=30, help="differential evolution's generations")
    ap.add_argument("--ratings-only", action="store_true", help="with --fit: keep the motor model, fit the ratings")
    args = ap.parse_args(argv)
    cohort = DEFAULT_COHORT
    if args.fit:
        cohort, provenance = fit_cohort(
            seed=args.seed,
            maxiter=args.maxiter,
            ratings_only=args.ratings_only,
            log=lambda s: print(s, file=sys.stderr),
        )
        print(json.dumps({name: getattr(cohort, name) for name in FITTED_FIELDS}, indent=2), file=sys.stderr)
        if args.write:
            _write_default(cohort, provenance, Path(__file__).with_name("default_cohort.py"))
    table = cohort_table(cohort)
    print(format_table(table))
    return 0 if all(table.checks().values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
