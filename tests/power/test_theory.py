"""Monte Carlo power against theory: a repeated-measures design whose power the noncentral F gives.

The synthetic generator is not the rig: subject ``i`` in condition ``j`` gives
``mu_j + u_i + e_ij`` with a subject intercept ``u_i ~ N(0, 1)`` and noise
``e_ij ~ N(0, sigma^2)`` (compound symmetry, so sphericity holds and the uncorrected F is
exact). Its power at N is ``P(F' > F_crit)`` with ``F'`` noncentral F on
``(k - 1, (k - 1)(N - 1))`` degrees of freedom and noncentrality
``lambda = N * sum_j (mu_j - mean(mu))^2 / sigma^2`` (e.g. Cohen 1988, ch. 8).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from app.analysis import anova
from app.power.engine import PowerTest, derive_seed, run_in_process

pytestmark = pytest.mark.nodb

MEANS = np.array([0.0, 0.35, 0.7])
SIGMA = 1.0


class SyntheticRM:
    """One within factor of three levels, through the engine's Monte Carlo loop and our ANOVA."""

    tests = [PowerTest("synthetic: condition", "y", "condition", "anova", "np2_90")]
    notes: list[str] = []

    def outcomes(self, seed, sizes, alpha):
        rng = np.random.default_rng(derive_seed(seed, "synthetic"))
        n_max, k = max(sizes), MEANS.size
        y = MEANS + rng.standard_normal((n_max, 1)) + SIGMA * rng.standard_normal((n_max, k))
        sig = np.full((1, len(sizes)), np.nan)
        width = np.full((1, len(sizes)), np.nan)
        for j, n in enumerate(sizes):
            data = {
                "subject": np.repeat(np.arange(n), k),
                "condition": np.tile(np.arange(k), n),
                "value": y[:n].ravel(),
            }
            row = anova(data, dv="value", within=["condition"], subject="subject").row("condition")
            sig[0, j] = row["p"] < alpha
            width[0, j] = row["np2_ci_high"] - row["np2_ci_low"]
        return sig, width


def noncentral_f_power(n: int, alpha: float) -> float:
    k = MEANS.size
    df1, df2 = k - 1, (k - 1) * (n - 1)
    lam = n * float(np.sum((MEANS - MEANS.mean()) ** 2)) / SIGMA**2
    return float(stats.ncf.sf(stats.f.ppf(1 - alpha, df1, df2), df1, df2, lam))


def test_monte_carlo_power_agrees_with_the_noncentral_f():
    sizes, studies, alpha = [6, 12, 24], 1500, 0.05
    out = run_in_process(SyntheticRM(), sizes=sizes, studies=studies, seed=12, alpha=alpha).as_json()
    for b in out["tests"][0]["by_n"]:
        theory = noncentral_f_power(b["n"], alpha)
        se = np.sqrt(theory * (1 - theory) / studies)
        # tolerance: 3 Monte Carlo standard errors (about 0.035 at power 0.5 with 1500 studies)
        assert abs(b["power"] - theory) <= 3 * se, (b["n"], b["power"], theory)
        assert b["ci"][0] <= theory <= b["ci"][1] or abs(b["power"] - theory) <= 3 * se
    # the design spans low to high power, so the check means something
    powers = [noncentral_f_power(n, alpha) for n in sizes]
    assert powers[0] < 0.5 < powers[-1]
