"""Shared helpers for the analysis tests: reference datasets and tolerance checks."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pingouin as pg
import pytest

#: Relative tolerance when comparing with statsmodels, pingouin and scipy.
RTOL = 1e-8


def close(actual, expected, rtol: float = RTOL, atol: float = 0.0) -> None:
    """assert_allclose with the suite's stated tolerance."""
    np.testing.assert_allclose(actual, expected, rtol=rtol, atol=atol)


@pytest.fixture(scope="session")
def pg_dataset():
    """Load one of pingouin's bundled datasets (offline CSV files inside the package)."""
    cache: dict[str, pd.DataFrame] = {}

    def load(name: str) -> pd.DataFrame:
        if name not in cache:
            cache[name] = pg.read_dataset(name)
        return cache[name].copy()

    return load


def rm_data(
    n_subjects: int, shape: tuple[int, ...], seed: int, names=None, heteroscedastic: bool = True
) -> pd.DataFrame:
    """Long-format repeated-measures data with unequal variances (so epsilon < 1)."""
    rng = np.random.default_rng(seed)
    names = names or [f"f{i}" for i in range(len(shape))]
    grids = np.meshgrid(*[np.arange(k) for k in shape], indexing="ij")
    cells = np.column_stack([g.ravel() for g in grids])
    rows = []
    for s in range(n_subjects):
        base = rng.normal(0, 1)
        slope = rng.normal(0, 0.8)
        for cell in cells:
            scale = 1.0 + (cell.sum() if heteroscedastic else 0)
            value = base + slope * cell[0] + 0.3 * cell.sum() + rng.normal(0, scale)
            rows.append({"subject": f"s{s:02d}", **{n: f"{n}_{c}" for n, c in zip(names, cell)}, "y": value})
    return pd.DataFrame(rows)
