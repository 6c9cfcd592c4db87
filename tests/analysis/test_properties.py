"""Property tests: the ANOVA does not depend on row order, level labels or dv offset."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.analysis import anova

from .conftest import close


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    n=st.integers(4, 9),
    k=st.integers(2, 4),
    offset=st.floats(-100, 100),
    scale=st.floats(0.1, 10),
)
def test_invariances_of_two_way_rm(seed, n, k, offset, scale):
    rng = np.random.default_rng(seed)
    subj = np.repeat(np.arange(n), 2 * k)
    a = np.tile(np.repeat(["x", "y"], k), n)
    b = np.tile(np.arange(k), 2 * n)
    y = rng.normal(size=subj.size) + 0.3 * b
    base = anova({"s": subj, "a": a, "b": b, "y": y}, "y", within=["a", "b"], subject="s")
    perm = rng.permutation(subj.size)
    relabel = {
        "s": [f"p{v}" for v in (n - subj)[perm]],
        "a": a[perm],
        "b": [f"level {9 - v}" for v in b[perm]],
        "y": offset + scale * y[perm],
    }
    other = anova(relabel, "y", within=["a", "b"], subject="s")
    for r1, r2 in zip(base.rows, other.rows):
        close(r2["ss"], r1["ss"] * scale**2, rtol=1e-7)
        for key in ("F", "p", "np2", "ges", "eps_gg", "eps_hf", "mauchly_w", "p_mauchly"):
            if r1[key] is None:
                assert r2[key] is None
            else:
                close(r2[key], r1[key], rtol=1e-6, atol=1e-12)
