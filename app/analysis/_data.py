"""Input normalisation shared by the analysis functions: columns, factors, validation."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["as_columns", "factorize", "numeric_column", "as_name_list", "cell_means", "CellMeans"]


def as_name_list(names: str | Sequence[str] | None, role: str) -> list[str]:
    """Normalise a factor argument (``None``, a name or a list of names) to a list."""
    if names is None:
        return []
    if isinstance(names, str):
        return [names]
    out = list(names)
    for name in out:
        if not isinstance(name, str):
            raise ValueError(f"{role} must name columns as strings; got {name!r}")
    if len(set(out)) != len(out):
        raise ValueError(f"{role} lists a column twice: {out}")
    return out


def as_columns(data: Any, names: Sequence[str]) -> dict[str, np.ndarray]:
    """Pick the named columns out of ``data`` as equal-length 1-D arrays.

    ``data`` is a mapping of column name to sequence, a sequence of mappings (one per
    row), or anything with ``columns`` and ``__getitem__`` (a data frame).
    """
    names = list(dict.fromkeys(names))
    if isinstance(data, Mapping) or (hasattr(data, "columns") and hasattr(data, "__getitem__")):
        available = list(data.keys()) if isinstance(data, Mapping) else list(data.columns)
        cols = {}
        for name in names:
            if name not in available:
                raise ValueError(f"column {name!r} not found in data; available columns: {available}")
            cols[name] = _as_1d(data[name], name)
    elif isinstance(data, Sequence) and not isinstance(data, (str, bytes)):
        cols = {}
        for name in names:
            values = []
            for i, record in enumerate(data):
                if not isinstance(record, Mapping):
                    raise ValueError(
                        f"data must be a mapping of columns or a sequence of mappings; "
                        f"row {i} is {type(record).__name__}"
                    )
                if name not in record:
                    raise ValueError(f"column {name!r} missing from row {i} of data")
                values.append(record[name])
            cols[name] = _as_1d(values, name)
    else:
        raise ValueError(
            f"data must be a mapping of column name to sequence, or a sequence of mappings; got {type(data).__name__}"
        )
    lengths = {name: len(col) for name, col in cols.items()}
    if len(set(lengths.values())) > 1:
        raise ValueError(f"columns have different lengths: {lengths}")
    return cols


def _as_1d(values: Any, name: str) -> np.ndarray:
    if isinstance(values, np.ndarray) or hasattr(values, "to_numpy"):
        arr = np.asarray(values)
    else:
        values = list(values)
        try:
            arr = np.asarray(values)
        except ValueError:  # ragged entries
            arr = np.empty(len(values), dtype=object)
            arr[:] = values
        # numpy turns [1, "a"] into two strings; keep the original objects instead.
        if arr.dtype.kind in "US" and not all(isinstance(v, str) for v in values):
            arr = np.empty(len(values), dtype=object)
            arr[:] = values
    if arr.ndim != 1:
        raise ValueError(f"column {name!r} must be one-dimensional; got shape {arr.shape}")
    return arr


def numeric_column(arr: np.ndarray, name: str, role: str = "dv") -> np.ndarray:
    """The column as float64; ``None`` becomes NaN; anything non-numeric is an error."""
    if arr.dtype.kind in "fiu":
        return arr.astype(np.float64, copy=False)
    if arr.dtype.kind == "b":
        raise ValueError(f"column {name!r} ({role}) must be numeric; it holds booleans")
    out = np.empty(arr.shape[0], dtype=np.float64)
    for i, v in enumerate(arr):
        if v is None:
            out[i] = np.nan
            continue
        if isinstance(v, (bool, np.bool_, str, bytes)):
            raise ValueError(f"column {name!r} ({role}) must be numeric; row {i} holds {v!r}")
        try:
            out[i] = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"column {name!r} ({role}) must be numeric; row {i} holds {v!r}") from None
    return out


def _is_missing(v: Any) -> bool:
    return v is None or (isinstance(v, (float, np.floating)) and np.isnan(v))


def factorize(arr: np.ndarray, name: str) -> tuple[list, np.ndarray]:
    """Levels (sorted when they sort, else in order of appearance) and integer codes."""
    if arr.dtype.kind in "iub":
        levels, codes = np.unique(arr, return_inverse=True)
        return levels.tolist(), codes.astype(np.intp)
    if arr.dtype.kind == "f":
        bad = np.flatnonzero(np.isnan(arr))
        if bad.size:
            raise ValueError(f"column {name!r} has a missing value (row {bad[0]})")
        levels, codes = np.unique(arr, return_inverse=True)
        return levels.tolist(), codes.astype(np.intp)
    if arr.dtype.kind in "US":
        levels, codes = np.unique(arr, return_inverse=True)
        return levels.tolist(), codes.astype(np.intp)
    # Object column: hashing is much faster than sorting Python objects row by row.
    values = arr.tolist()
    levels = list(dict.fromkeys(values))
    for v in levels:
        if _is_missing(v):
            raise ValueError(f"column {name!r} has a missing value (row {values.index(v)})")
    try:
        levels = sorted(levels)
    except TypeError:
        pass
    index = {v: i for i, v in enumerate(levels)}
    codes = np.fromiter(map(index.__getitem__, values), dtype=np.intp, count=len(values))
    return levels, codes


@dataclass(frozen=True)
class CellMeans:
    """Subject x cell table of means of a repeated-measures design, complete subjects only.

    Attributes
    ----------
    Y : ndarray, shape (n_subjects, n_cells)
        Cell means, cells in C order of the within factors (first factor slowest).
    subjects : list
        Subject labels of the rows of ``Y``.
    levels : list of list
        Levels of each within factor.
    shape : tuple of int
        Levels per within factor.
    keep_rows : ndarray of bool
        Input rows used (those with a dv).
    complete : ndarray of bool
        For each subject of ``all_subjects``, whether it had every cell.
    subject_codes : ndarray
        Subject code (index into ``all_subjects``) of each kept input row.
    all_subjects : list
        Every subject seen, complete or not.
    """

    Y: np.ndarray
    subjects: list
    levels: list
    shape: tuple
    keep_rows: np.ndarray
    complete: np.ndarray
    subject_codes: np.ndarray
    all_subjects: list


def cell_means(cols: dict[str, np.ndarray], dv: str, subject: str, within: list[str], notes: list[str]) -> CellMeans:
    """Average rows per subject x cell and drop subjects missing a cell, with notes.

    Raises
    ------
    ValueError
        If the dv is not numeric or infinite, a within factor has fewer than 2 levels,
        or no subject is complete.
    """
    y = numeric_column(cols[dv], dv)
    if np.isinf(y).any():
        row = int(np.flatnonzero(np.isinf(y))[0])
        raise ValueError(f"column {dv!r} (dv) must be finite; row {row} is {y[row]}")
    keep = ~np.isnan(y)
    n_missing = int(y.size - keep.sum())
    if n_missing:
        notes.append(f"Dropped {n_missing} row(s) with a missing {dv!r}.")
    y = y[keep]
    s_levels, s_codes = factorize(cols[subject][keep], subject)
    coded = [factorize(cols[name][keep], name) for name in within]
    for name, (levels, _) in zip(within, coded):
        if len(levels) < 2:
            raise ValueError(f"within factor {name!r} needs at least 2 levels; found {len(levels)}: {levels}")
    shape = tuple(len(levels) for levels, _ in coded)
    n_cells = int(np.prod(shape))
    n_s = len(s_levels)
    cell = np.ravel_multi_index([c for _, c in coded], shape) if len(shape) > 1 else coded[0][1]
    idx = s_codes * n_cells + cell
    counts = np.bincount(idx, minlength=n_s * n_cells).reshape(n_s, n_cells)
    sums = np.bincount(idx, weights=y, minlength=n_s * n_cells).reshape(n_s, n_cells)
    used = counts[counts > 0]
    if used.size and used.max() > 1:
        lo, hi = int(used.min()), int(used.max())
        spread = f"{lo}" if lo == hi else f"{lo}-{hi}"
        notes.append(
            f"Averaged several trials per subject x cell: {y.size} rows into {used.size} "
            f"means ({spread} rows per subject x cell)."
        )
    complete = (counts > 0).all(axis=1)
    if not complete.all():
        dropped = np.flatnonzero(~complete)
        described = []
        for i in dropped[:10]:
            missing = np.flatnonzero(counts[i] == 0)
            where = ", ".join(
                "/".join(str(coded[j][0][k]) for j, k in enumerate(np.unravel_index(m, shape))) for m in missing[:3]
            )
            more = f" and {missing.size - 3} more" if missing.size > 3 else ""
            described.append(f"{s_levels[i]!r} (missing {where}{more})")
        tail = f"; and {dropped.size - 10} more" if dropped.size > 10 else ""
        notes.append(
            f"Dropped {dropped.size} subject(s) with a missing cell (listwise deletion): "
            + "; ".join(described)
            + tail
            + "."
        )
    if not complete.any():
        raise ValueError(f"no subject has a value in every cell of {within}; nothing to analyse")
    Y = sums[complete] / counts[complete]
    return CellMeans(
        Y=Y,
        subjects=[s_levels[i] for i in np.flatnonzero(complete)],
        levels=[lv for lv, _ in coded],
        shape=shape,
        keep_rows=keep,
        complete=complete,
        subject_codes=s_codes,
        all_subjects=s_levels,
    )
