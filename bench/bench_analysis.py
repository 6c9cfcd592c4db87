"""Benchmark of app.analysis: two-way repeated-measures ANOVA against pingouin.rm_anova.

Run with ``.venv/bin/python -m bench bench_analysis``. The data are 280 subjects x
12 mass sets x 3 box sizes = 10,080 rows, one value per cell; both functions get the
same pandas DataFrame and must agree to 1e-8 relative.
"""

from __future__ import annotations

import time

import numpy as np

from app.analysis import anova, fit_psychometric

N_SUBJECTS = 280
TARGET_SPEEDUP = 5.0


def make_data(seed: int = 0):
    """Long-format two-way RM data (subject, mass_set, size, plf) as a DataFrame."""
    import pandas as pd

    rng = np.random.default_rng(seed)
    subjects = np.repeat([f"s{i:03d}" for i in range(N_SUBJECTS)], 36)
    mass_set = np.tile(np.repeat([f"m{j:02d}" for j in range(12)], 3), N_SUBJECTS)
    size = np.tile(["L", "M", "S"], N_SUBJECTS * 12)
    subject_effect = np.repeat(rng.normal(0.0, 0.3, N_SUBJECTS), 36)
    size_effect = np.tile([0.5, 0.2, 0.0], N_SUBJECTS * 12)
    plf = 2.4 + subject_effect + size_effect + rng.normal(0.0, 0.15, subjects.size)
    return pd.DataFrame({"subject": subjects, "mass_set": mass_set, "size": size, "plf": plf})


def _best_of(fn, repeat: int) -> tuple[float, object]:
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> None:
    """Print the benchmark table (markdown)."""
    import pingouin as pg

    df = make_data()
    ours_t, ours = _best_of(lambda: anova(df, dv="plf", within=["mass_set", "size"], subject="subject"), 20)
    theirs_t, theirs = _best_of(
        lambda: pg.rm_anova(df, dv="plf", within=["mass_set", "size"], subject="subject", effsize="ng2"),
        5,
    )
    rel = 0.0
    for i, source in enumerate(["mass_set", "size", "mass_set * size"]):
        row = ours.row(source)
        for key, col in (
            ("ss", "SS"),
            ("F", "F"),
            ("p", "p_unc"),
            ("ges", "ng2"),
            ("eps_gg", "eps"),
            ("p_gg", "p_GG_corr"),
        ):
            ref = float(theirs[col].iloc[i])
            rel = max(rel, abs(row[key] - ref) / max(abs(ref), 1e-300))
    speedup = theirs_t / ours_t
    print("| figure | measured | baseline (same run) | target |")
    print("|---|---|---|---|")
    print(
        f"| `anova` two-way RM, {len(df):,} rows | {ours_t * 1e3:.2f} ms "
        f"| pingouin.rm_anova {theirs_t * 1e3:.2f} ms | ≥ {TARGET_SPEEDUP:.0f}× faster |"
    )
    print(
        f"| speed-up | {speedup:.1f}× | 1× | ≥ {TARGET_SPEEDUP:.0f}× "
        f"({'met' if speedup >= TARGET_SPEEDUP else 'NOT met'}) |"
    )
    print(
        f"| max relative difference (SS, F, p, ges, ε_GG, p_GG) | {rel:.1e} | 0 | ≤ 1e-8 "
        f"({'met' if rel <= 1e-8 else 'NOT met'}) |"
    )
    _bench_psychometric()


def _bench_psychometric() -> None:
    """One default psychometric fit (lapse, profile intervals, 200-sample deviance test)
    beside the GLM without lapse or intervals, measured in the same run."""
    levels = [0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.07]
    heavier, total = [1, 3, 6, 11, 15, 18, 19], [20] * 7
    fit_t, _ = _best_of(lambda: fit_psychometric(levels, heavier, total), 10)
    glm_t, _ = _best_of(lambda: fit_psychometric(levels, heavier, total, n_boot=0, lapse=0.0), 10)
    print(
        f"| `fit_psychometric` default call (7 levels) | {fit_t * 1e3:.1f} ms "
        f"| GLM, no lapse, intervals only {glm_t * 1e3:.1f} ms | ≤ 50 ms ({'met' if fit_t <= 0.05 else 'NOT met'}) |"
    )


if __name__ == "__main__":
    main()
