"""Four-panel trial figure (displacement, velocity, acceleration, load force; the chapter's Fig. 9)."""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: files and SVG strings only
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from .simulate import SimResult  # noqa: E402

__all__ = ["plot_trial", "trial_svg"]

_PANELS = (
    ("x", "displacement (m)"),
    ("v", "velocity (m/s)"),
    ("a", "acceleration (m/s²)"),
    ("force", "load force (N)"),
)


def plot_trial(res: SimResult, path_or_axes=None, *, title: str | None = None, fmt: str | None = None) -> Figure:
    """Draw a trial's displacement, velocity, acceleration and load force against time.

    Parameters
    ----------
    res : SimResult
        The trial.
    path_or_axes : str, path-like, sequence of 4 Axes, or None
        Where to draw: a file to save (format from the suffix or ``fmt``), four
        existing axes, or None for a new figure only.
    title : str, optional
        Figure title.
    fmt : str, optional
        File format when saving (e.g. ``"svg"``).

    Returns
    -------
    matplotlib.figure.Figure
        The figure drawn on.
    """
    if path_or_axes is not None and not isinstance(path_or_axes, (str, Path)):
        axes = list(path_or_axes)
        if len(axes) != 4:
            raise ValueError("path_or_axes must hold 4 axes")
        fig = axes[0].figure
    else:
        fig = Figure(figsize=(7.0, 8.0), constrained_layout=True)
        axes = fig.subplots(4, 1, sharex=True)
    for ax, (name, label) in zip(axes, _PANELS):
        ax.plot(res.t, getattr(res, name), lw=1.2)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    if res.fault is not None:
        axes[0].set_title(f"fault: {res.fault.reason} at t = {res.fault.time:.3f} s", color="C3", fontsize=9)
    if title:
        fig.suptitle(title)
    if isinstance(path_or_axes, (str, Path)):
        fig.savefig(path_or_axes, format=fmt, dpi=120)
    return fig


def trial_svg(res: SimResult, *, title: str | None = None) -> str:
    """Render :func:`plot_trial` as an SVG string (for HTML reports).

    Parameters
    ----------
    res : SimResult
        The trial.
    title : str, optional
        Figure title.

    Returns
    -------
    str
        The SVG document.
    """
    fig = plot_trial(res, title=title)
    buf = io.StringIO()
    fig.savefig(buf, format="svg")
    plt.close(fig)
    return buf.getvalue()
