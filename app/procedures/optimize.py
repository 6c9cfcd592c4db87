"""Bayesian optimization by ask and tell over the unit cube: a Gaussian process and expected improvement.

Pure and deterministic: every function takes the observations so far and a seed and
returns the same numbers in every process. Points are in the unit cube ``[0, 1]^d`` (the
caller maps its parameters onto it); objectives are numbers in ``[0, 1]``, higher better.
The model and its noise term are described in docs/optimize.md ("The optimizer").
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.stats import norm, qmc

if TYPE_CHECKING:
    from sklearn.gaussian_process import GaussianProcessRegressor

__all__ = [
    "CANDIDATES",
    "NOISE_BOUNDS",
    "Model",
    "Proposal",
    "initial_design",
    "fit_model",
    "candidates",
    "expected_improvement",
    "propose",
    "recommend",
    "AVOID_RADIUS",
]

#: Quasi-random candidates the acquisition and the recommendation are maximized over
#: (a power of two, as Sobol points want), plus local ones around the best observations.
CANDIDATES = 1024
LOCAL_CANDIDATES = 256
#: The white-noise variance of one observation, in objective units squared (SD 0.03 to
#: 0.3 on the [0, 1] objective): a rating is a coarse, noisy step, never interpolated.
NOISE_BOUNDS = (1e-3, 0.09)
#: The signal variance's bounds (the constant kernel), objective units squared.
SIGNAL_BOUNDS = (1e-3, 1.0)
#: Marginal-likelihood restarts after the one from the data-driven start (each costs a fit).
RESTARTS = 0
#: Expected improvement's margin (objective units): a point must promise more than this.
XI = 0.005
#: A proposal keeps this far (Euclidean, unit-cube units) from every point that faulted
#: the rig: a fault says nothing of the subject, so it is no observation, but the
#: setting and its neighbourhood are not tried again.
AVOID_RADIUS = 0.1


def _rng(seed: int, *purpose: int) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), *purpose])))


@dataclass(frozen=True)
class Model:
    """A Gaussian process fitted to the observations (objective units).

    Attributes
    ----------
    gp : sklearn.gaussian_process.GaussianProcessRegressor
        Fitted to the centred objectives.
    offset : float
        The mean objective, added back to the predictions.
    length_scales : numpy.ndarray
        The Matérn kernel's length-scale per dimension (unit-cube units): the smaller,
        the more the objective changes along that parameter.
    noise : float
        The fitted white-noise variance.
    """

    gp: GaussianProcessRegressor
    offset: float
    length_scales: np.ndarray
    noise: float

    def predict(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The posterior mean and SD of the noise-free objective.

        Parameters
        ----------
        x : numpy.ndarray
            ``(n, d)`` points in the unit cube.

        Returns
        -------
        (mean, sd) : tuple of numpy.ndarray
            ``(n,)`` each, objective units.
        """
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        mean, cov_sd = self.gp.predict(x, return_std=True)
        # return_std includes the white noise; the objective of a setting does not
        var = np.maximum(cov_sd**2 - self.noise, 1e-12)
        return mean + self.offset, np.sqrt(var)


@dataclass(frozen=True)
class Proposal:
    """The next point to try.

    Attributes
    ----------
    x : numpy.ndarray
        ``(d,)`` point in the unit cube.
    predicted : float or None
        The model's mean there (None for a space-filling point before any model).
    predicted_sd : float or None
        The model's SD there.
    """

    x: np.ndarray
    predicted: float | None
    predicted_sd: float | None


def initial_design(d: int, n: int, seed: int) -> np.ndarray:
    """The first ``n`` points: a Latin hypercube with its discrepancy optimized (scipy ``qmc``).

    Parameters
    ----------
    d : int
        Dimensions.
    n : int
        Points.
    seed : int
        The search's seed.

    Returns
    -------
    numpy.ndarray
        ``(n, d)`` in the unit cube; the same for the same arguments.
    """
    sampler = qmc.LatinHypercube(d=d, optimization="random-cd", rng=_rng(seed, 1))
    return sampler.random(n)


def fit_model(x: np.ndarray, y: np.ndarray, *, seed: int) -> Model:
    """Fit the Gaussian process: constant × Matérn 5/2 (one length-scale per dimension) + white noise.

    The hyperparameters maximize the marginal likelihood by L-BFGS-B from a start set by
    the data: the signal variance at the objectives' variance, a quarter of it as noise,
    every length-scale 0.3 (and :data:`RESTARTS` further starts drawn from the seed).

    Parameters
    ----------
    x : numpy.ndarray
        ``(n, d)`` points in the unit cube.
    y : numpy.ndarray
        ``(n,)`` objectives.
    seed : int
        Seed of the restarts.

    Returns
    -------
    Model
    """
    # scikit-learn is imported here, not at the top: every process that reads a protocol
    # imports this module (the rig's trial process, the tablet's workers), and importing
    # sklearn.gaussian_process costs about a second and loads pandas where it is installed.
    from sklearn.exceptions import ConvergenceWarning  # noqa: PLC0415
    from sklearn.gaussian_process import GaussianProcessRegressor  # noqa: PLC0415
    from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel  # noqa: PLC0415

    x = np.atleast_2d(np.asarray(x, dtype=np.float64))
    y = np.asarray(y, dtype=np.float64)
    d = x.shape[1]
    # one fit from where the data put the likely hyperparameters, instead of restarts: a
    # proposal costs one fit (restarts from random starts did not lower the check's regret)
    spread = float(np.var(y)) if len(y) > 1 else 0.05
    kernel = ConstantKernel(float(np.clip(spread, *SIGNAL_BOUNDS)), SIGNAL_BOUNDS) * Matern(
        length_scale=np.full(d, 0.3), length_scale_bounds=(0.05, 5.0), nu=2.5
    ) + WhiteKernel(float(np.clip(spread / 4, *NOISE_BOUNDS)), NOISE_BOUNDS)
    offset = float(y.mean())
    gp = GaussianProcessRegressor(
        kernel=kernel,
        normalize_y=False,
        n_restarts_optimizer=RESTARTS,
        random_state=int(_rng(seed, 2).integers(2**31)),
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        gp.fit(x, y - offset)
    params = gp.kernel_.get_params()
    scales = np.atleast_1d(np.asarray(params["k1__k2__length_scale"], dtype=np.float64))
    return Model(gp=gp, offset=offset, length_scales=scales, noise=float(params["k2__noise_level"]))


def candidates(d: int, seed: int, *purpose: int, around: np.ndarray | None = None) -> np.ndarray:
    """Points to maximize over: scrambled Sobol points, and Gaussian steps around ``around``.

    Parameters
    ----------
    d : int
        Dimensions.
    seed : int
        The search's seed.
    *purpose : int
        Further seed words (which proposal, or the recommendation).
    around : numpy.ndarray, optional
        ``(k, d)`` points to search near (SD 0.05 per dimension, clipped to the cube).

    Returns
    -------
    numpy.ndarray
        ``(m, d)``.
    """
    rng = _rng(seed, 3, *purpose)
    points = [qmc.Sobol(d=d, scramble=True, rng=rng).random(CANDIDATES)]
    if around is not None and len(around):
        around = np.atleast_2d(around)
        picks = around[rng.integers(len(around), size=LOCAL_CANDIDATES)]
        points.append(np.clip(picks + 0.05 * rng.standard_normal(picks.shape), 0.0, 1.0))
    return np.vstack(points)


def expected_improvement(mean: np.ndarray, sd: np.ndarray, best: float, xi: float = XI) -> np.ndarray:
    """Expected improvement over ``best`` of a Gaussian belief (maximization).

    Parameters
    ----------
    mean, sd : numpy.ndarray
        The posterior at the candidates.
    best : float
        The incumbent: the best posterior mean at a point already tried.
    xi : float
        Margin.

    Returns
    -------
    numpy.ndarray
        ``E[max(f - best - xi, 0)]``.
    """
    sd = np.maximum(sd, 1e-9)
    z = (mean - best - xi) / sd
    return (mean - best - xi) * norm.cdf(z) + sd * norm.pdf(z)


def _top(x: np.ndarray, mean: np.ndarray, k: int = 5) -> np.ndarray:
    return x[np.argsort(-mean, kind="stable")[:k]]


def _clear(points: np.ndarray, avoid: np.ndarray | None) -> np.ndarray:
    # which points keep AVOID_RADIUS from every avoided one
    if avoid is None or not len(avoid):
        return np.ones(len(points), dtype=bool)
    gap = np.linalg.norm(points[:, None, :] - np.atleast_2d(avoid)[None, :, :], axis=2)
    return gap.min(axis=1) >= AVOID_RADIUS


def _farthest(pool: np.ndarray, x: np.ndarray, avoid: np.ndarray) -> np.ndarray:
    # the candidate farthest from every point tried or avoided (space-filling)
    taken = np.vstack([np.atleast_2d(avoid), x]) if len(x) else np.atleast_2d(avoid)
    gap = np.linalg.norm(pool[:, None, :] - taken[None, :, :], axis=2).min(axis=1)
    return pool[int(np.argmax(gap))]


def propose(
    x: np.ndarray,
    y: np.ndarray,
    *,
    seed: int,
    index: int,
    n_initial: int,
    model: Model | None = None,
    avoid: np.ndarray | None = None,
) -> Proposal:
    """The point of proposal ``index``: the initial design's, then the maximum of expected improvement.

    Parameters
    ----------
    x : numpy.ndarray
        ``(n, d)`` points tried (counted trials), in order; ``(0, d)`` before the first.
    y : numpy.ndarray
        ``(n,)`` their objectives.
    seed : int
        The search's seed.
    index : int
        The proposal's index within the search (0-based; ``n`` when no trial was left out).
    n_initial : int
        Space-filling points before the model decides.
    model : Model, optional
        :func:`fit_model` of ``(x, y)``, if already fitted.
    avoid : numpy.ndarray, optional
        ``(k, d)`` points that faulted the rig: the proposal keeps :data:`AVOID_RADIUS`
        from each (a design point too close is replaced by the candidate farthest from
        every point tried or avoided).

    Returns
    -------
    Proposal
    """
    x = np.asarray(x, dtype=np.float64)
    avoid = None if avoid is None or not len(avoid) else np.atleast_2d(np.asarray(avoid, dtype=np.float64))
    if x.ndim != 2:
        raise ValueError("x must have shape (n, d), (0, d) before the first trial")
    d = int(x.shape[1])
    if index < n_initial or len(y) < 2:
        design = initial_design(d, n_initial, seed)
        point = design[index] if index < n_initial else _rng(seed, 4, index).random(d)
        if avoid is not None and not _clear(point[None, :], avoid)[0]:
            point = _farthest(candidates(d, seed, 7, index), x, avoid)
        if model is None and len(y) >= 2:
            model = fit_model(x, y, seed=seed)
        if model is None:
            return Proposal(point, None, None)
        m, s = model.predict(point[None, :])
        return Proposal(point, float(m[0]), float(s[0]))
    if model is None:
        model = fit_model(x, y, seed=seed)
    observed_mean, _ = model.predict(x)
    best = float(observed_mean.max())
    pool = candidates(x.shape[1], seed, 5, index, around=_top(x, observed_mean))
    mean, sd = model.predict(pool)
    ei = expected_improvement(mean, sd, best)
    clear = _clear(pool, avoid)
    if not clear.any():
        point = _farthest(pool, x, avoid)
        m, s = model.predict(point[None, :])
        return Proposal(point, float(m[0]), float(s[0]))
    ei[~clear] = -np.inf
    i = int(np.argmax(ei))
    return Proposal(pool[i], float(mean[i]), float(sd[i]))


def recommend(
    model: Model, x: np.ndarray, *, seed: int, avoid: np.ndarray | None = None
) -> tuple[np.ndarray, float, float, np.ndarray]:
    """The recommended point: the maximum of the posterior mean, and a range of near-equal points.

    Parameters
    ----------
    model : Model
    x : numpy.ndarray
        ``(n, d)`` points tried (they are candidates too).
    seed : int
        The search's seed.
    avoid : numpy.ndarray, optional
        ``(k, d)`` points that faulted the rig: no candidate within
        :data:`AVOID_RADIUS` of one is recommended.

    Returns
    -------
    (point, mean, sd, interval)
        ``point`` ``(d,)``; its posterior mean and SD; ``interval`` ``(d, 2)``: per
        dimension, the lowest and highest value among the candidates whose posterior
        mean is within one posterior SD (of the recommendation) of its mean -- the
        settings the model cannot tell from the recommendation.
    """
    x = np.atleast_2d(np.asarray(x, dtype=np.float64))
    observed_mean, _ = model.predict(x)
    pool = np.vstack([x, candidates(x.shape[1], seed, 6, around=_top(x, observed_mean))])
    if avoid is not None and len(avoid):
        clear = _clear(pool, np.atleast_2d(np.asarray(avoid, dtype=np.float64)))
        pool = pool[clear] if clear.any() else pool
    mean, sd = model.predict(pool)
    i = int(np.argmax(mean))
    near = pool[mean >= mean[i] - sd[i]]
    interval = np.column_stack([near.min(axis=0), near.max(axis=0)])
    return pool[i], float(mean[i]), float(sd[i]), interval
