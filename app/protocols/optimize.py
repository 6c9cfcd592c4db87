"""Optimize protocols: each box size's search replayed from its counted trials.

A protocol with ``optimize`` searches, per box size, the assist setting that maximizes
the subject's objective (:func:`objective_value` of the trial's answers and metrics).
:func:`optimize_run` is a pure function of the protocol, the box, the session seed and
the counted search trials (completed, not faulted, in slot order): it fits the model
(:mod:`app.procedures.optimize`) and says what the next search trial presents, the
current recommendation, and the model's surface. :func:`confirm_stimulus` gives what a
confirmation trial presents. docs/optimize.md has the details.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from app.procedures import optimize as engine
from app.protocols.errors import ProtocolError
from app.protocols.schedule import _hash_seed
from app.protocols.schema import OPTIMIZE_PARAMETERS, OptimizeSpec, Protocol

__all__ = [
    "LOAD_FORCE_SCALE_N",
    "ACCELERATION_SCALE_M_S2",
    "SURFACE_POINTS",
    "OptimizeTrial",
    "OptimizeStimulus",
    "Recommendation",
    "Surface",
    "OptimizeRun",
    "derive_optimize_seed",
    "ordered_point",
    "objective_terms",
    "objective_value",
    "optimize_run",
    "confirm_stimulus",
]

#: A cost term is ``scale / (scale + value)``: 1 at no force, 0.5 at the scale. The
#: scales are about the chapter's peak load force and peak acceleration at its best
#: mass sets, so the terms spread over the middle of [0, 1] (docs/optimize.md).
LOAD_FORCE_SCALE_N = 1.0
ACCELERATION_SCALE_M_S2 = 1.0
#: Grid points per axis of :class:`Surface`.
SURFACE_POINTS = 21


_PARAMETER_ORDER = {name: i for i, (name, *_rest) in enumerate(OPTIMIZE_PARAMETERS)}


def ordered_point(point: Mapping[str, float]) -> dict[str, float]:
    """A point's parameters in the protocol's order (m1, m2, amplitude, rate, floor).

    A stored stimulus may come back with its keys in another order (PostgreSQL's JSONB
    keeps an object's keys sorted by length), so whatever shows or lists a point orders it.

    Parameters
    ----------
    point : mapping of str to float
        Parameter name to value.

    Returns
    -------
    dict of str to float
        The same values, in :data:`OPTIMIZE_PARAMETERS` order.
    """
    return {k: float(point[k]) for k in sorted(point, key=lambda k: _PARAMETER_ORDER.get(k, len(_PARAMETER_ORDER)))}


def derive_optimize_seed(session_seed: int, box: str) -> int:
    """Seed of one box size's search within a session.

    ``SHA-256`` of the JSON text ``["assistlab.optimize-seed.v1", session_seed, box]``,
    first 8 bytes big-endian shifted right by one (as :func:`app.protocols.derive_trial_seed`).

    Parameters
    ----------
    session_seed : int
    box : str
        The box size's name.

    Returns
    -------
    int
        ``0 <= seed < 2**63``.
    """
    return _hash_seed(["assistlab.optimize-seed.v1", int(session_seed), str(box)])


@dataclass(frozen=True)
class OptimizeTrial:
    """One counted search trial, as stored.

    Attributes
    ----------
    point : dict of str to float
        The searched parameters tried (``"m1"``, ``"m2"``, ``"amplitude"``, ``"rate"``,
        ``"floor"``; the stimulus' ``point``).
    answers : list of dict
        The trial's answers (``app.responses.models.answer_dict`` shape).
    metrics : dict of str to float
        At least ``peak_load_force`` (N) and ``peak_acceleration`` (m/s²).
    """

    point: dict[str, float]
    answers: list[dict]
    metrics: dict[str, float]


@dataclass(frozen=True)
class OptimizeStimulus:
    """What an optimize trial presents; stored on the trial (``to_dict``).

    Attributes
    ----------
    box : str
    phase : {"search", "confirm"}
    proposal : int or None
        The search trial's index within its box size's search (None in confirmation).
    arm : {"recommended", "fixed"} or None
        The confirmation arm (None in the search).
    law : {"constant", "exponential"}
    point : dict of str to float
        The searched parameters' values (the recommendation's for ``arm="recommended"``;
        empty for ``arm="fixed"``).
    masses : dict
        The mass condition the rig renders, as ``Condition.to_dict()["mass"]``
        (``{"kind": "constant", "label": None, "m1": .., "m2": ..}`` or the exponential
        law's ``final, amplitude, rate, threshold, m2``).
    predicted, predicted_sd : float or None
        The model's objective there (None before there is a model, and for the fixed arm).
    """

    box: str
    phase: Literal["search", "confirm"]
    proposal: int | None
    arm: Literal["recommended", "fixed"] | None
    law: str
    point: dict[str, float]
    masses: dict[str, Any]
    predicted: float | None = None
    predicted_sd: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form, for the trial's stored stimulus.

        Returns
        -------
        dict
            The attributes and ``"kind": "optimize"``.
        """
        return {
            "kind": "optimize",
            "box": self.box,
            "phase": self.phase,
            "proposal": self.proposal,
            "arm": self.arm,
            "law": self.law,
            "point": {k: float(v) for k, v in self.point.items()},
            "masses": dict(self.masses),
            "predicted": self.predicted,
            "predicted_sd": self.predicted_sd,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | OptimizeStimulus) -> OptimizeStimulus:
        """Read a stored stimulus back.

        Parameters
        ----------
        data : mapping or OptimizeStimulus

        Returns
        -------
        OptimizeStimulus

        Raises
        ------
        ProtocolError
            Not an optimize stimulus, or a key is missing.
        """
        if isinstance(data, OptimizeStimulus):
            return data
        if data.get("kind") != "optimize":
            raise ProtocolError("not an optimize stimulus")
        keys = ("box", "phase", "proposal", "arm", "law", "point", "masses")
        missing = [k for k in keys if k not in data]
        if missing:
            raise ProtocolError(f"optimize stimulus lacks {', '.join(missing)}")
        return cls(
            box=str(data["box"]),
            phase=data["phase"],
            proposal=None if data["proposal"] is None else int(data["proposal"]),
            arm=data["arm"],
            law=str(data["law"]),
            point=ordered_point(data["point"]),
            masses=dict(data["masses"]),
            predicted=None if data.get("predicted") is None else float(data["predicted"]),
            predicted_sd=None if data.get("predicted_sd") is None else float(data["predicted_sd"]),
        )


@dataclass(frozen=True)
class Recommendation:
    """The setting the model rates best, with its uncertainty.

    Attributes
    ----------
    point : dict of str to float
        The maximum of the posterior mean over the search space (searched parameters).
    predicted, predicted_sd : float
        The posterior mean and SD of the objective there.
    interval : dict of str to (float, float)
        Per searched parameter, the lowest and highest value among the settings whose
        posterior mean is within one ``predicted_sd`` of ``predicted``: the settings
        the model cannot yet tell from the recommendation.
    """

    point: dict[str, float]
    predicted: float
    predicted_sd: float
    interval: dict[str, tuple[float, float]]


@dataclass(frozen=True)
class Surface:
    """The model's estimate over two parameters, the others at the recommendation.

    The two are the searched parameters with the shortest fitted length-scales (relative
    to their range): those along which the objective changes most.

    Attributes
    ----------
    x, y : str
        The parameters of the columns and the rows.
    xs, ys : list of float
        Grid values (:data:`SURFACE_POINTS` each, evenly spaced over the parameter's range).
    mean, sd : list of list of float
        ``mean[i][j]`` at ``(xs[j], ys[i])``.
    """

    x: str
    y: str
    xs: list[float]
    ys: list[float]
    mean: list[list[float]]
    sd: list[list[float]]


@dataclass(frozen=True)
class OptimizeRun:
    """One box size's search after its counted trials.

    Attributes
    ----------
    box : str
    budget : int
    observations : list of (dict, float)
        The counted trials' ``(point, objective)``, in order.
    next : OptimizeStimulus or None
        The next search trial; None once the budget is spent.
    recommended : Recommendation or None
        None before two trials are counted.
    surface : Surface or None
        None before two trials are counted, or with one searched parameter.
    finished : bool
        The budget is spent.
    seed : int
        The search's seed (:func:`derive_optimize_seed`).
    length_scales : dict of str to float
        The model's length-scale per searched parameter, in units of its range on the log
        scale the model works on (docs/optimize.md).
    """

    box: str
    budget: int
    observations: list[tuple[dict[str, float], float]]
    next: OptimizeStimulus | None
    recommended: Recommendation | None
    surface: Surface | None
    finished: bool
    seed: int = 0
    length_scales: dict[str, float] = field(default_factory=dict)


def _spec(protocol: Protocol) -> OptimizeSpec:
    if protocol.optimize is None:
        raise ProtocolError("this protocol has no optimize section")
    return protocol.optimize


def _get(answer: Any, name: str) -> Any:
    if isinstance(answer, Mapping):
        return answer.get(name)
    return getattr(answer, name, None)


def objective_terms(spec: OptimizeSpec, answers: Sequence[Any], metrics: Mapping[str, float]) -> dict[str, float]:
    """Each weighted term of the objective on [0, 1] (higher better).

    ``maneuverability``: ``(rating + 2) / 4``; ``performance.<criterion>``: ``(rating +
    3) / 6``; ``peak_load_force``: ``s / (s + PLF)`` with ``s`` =
    :data:`LOAD_FORCE_SCALE_N`; ``peak_acceleration``: the same with
    :data:`ACCELERATION_SCALE_M_S2`.

    Parameters
    ----------
    spec : OptimizeSpec
    answers : sequence of dict
        The trial's answers.
    metrics : mapping
        ``peak_load_force`` and ``peak_acceleration``.

    Returns
    -------
    dict of str to float
        The terms with a weight > 0.

    Raises
    ------
    ProtocolError
        A weighted rating or metric is missing.
    """
    w = spec.objective
    ratings: dict[str, float] = {}
    for answer in answers:
        kind = _get(answer, "kind")
        if kind == "maneuverability":
            ratings["maneuverability"] = float(_get(answer, "value"))
        elif kind == "performance":
            ratings[f"performance.{_get(answer, 'criterion')}"] = float(_get(answer, "value"))
    terms: dict[str, float] = {}
    if w.maneuverability > 0:
        if "maneuverability" not in ratings:
            raise ProtocolError("the trial has no maneuverability rating")
        terms["maneuverability"] = (ratings["maneuverability"] + 2.0) / 4.0
    for criterion, weight in w.performance.items():
        if weight > 0:
            name = f"performance.{criterion}"
            if name not in ratings:
                raise ProtocolError(f"the trial has no performance rating of {criterion!r}")
            terms[name] = (ratings[name] + 3.0) / 6.0
    for name, scale in (("peak_load_force", LOAD_FORCE_SCALE_N), ("peak_acceleration", ACCELERATION_SCALE_M_S2)):
        if getattr(w, name) > 0:
            value = metrics.get(name)
            if value is None or not math.isfinite(float(value)):
                raise ProtocolError(f"the trial has no {name}")
            terms[name] = scale / (scale + max(float(value), 0.0))
    return terms


def objective_value(spec: OptimizeSpec, answers: Sequence[Any], metrics: Mapping[str, float]) -> float:
    """The trial's objective: the weighted mean of :func:`objective_terms`, in [0, 1], higher better.

    Parameters
    ----------
    spec : OptimizeSpec
    answers : sequence of dict
        The trial's answers (``answer_dict`` shape).
    metrics : mapping
        ``peak_load_force`` (N) and ``peak_acceleration`` (m/s²).

    Returns
    -------
    float

    Raises
    ------
    ProtocolError
        A weighted rating or metric is missing.
    """
    w = spec.objective
    terms = objective_terms(spec, answers, metrics)
    weights = {
        "maneuverability": w.maneuverability,
        "peak_load_force": w.peak_load_force,
        "peak_acceleration": w.peak_acceleration,
        **{f"performance.{c}": v for c, v in w.performance.items()},
    }
    return float(sum(weights[k] * v for k, v in terms.items()) / w.total_weight)


# Each searched parameter's range maps onto [0, 1] on a log scale: a mass difference is
# felt relative to the mass (Weber's law) and a decay rate acts over decades, so equal
# steps of the model's coordinate are equal ratios (docs/optimize.md, "The optimizer").
def _unit(lo: float, hi: float, value: float) -> float:
    return (math.log(value) - math.log(lo)) / (math.log(hi) - math.log(lo))


def _value(lo: float, hi: float, u: float) -> float:
    # 12 significant digits: the stored point is the same on every platform
    v = math.exp(math.log(lo) + float(np.clip(u, 0.0, 1.0)) * (math.log(hi) - math.log(lo)))
    return float(f"{min(max(v, lo), hi):.12g}")


def _to_unit(spec: OptimizeSpec, point: Mapping[str, float]) -> np.ndarray:
    out = []
    for name, (lo, hi) in spec.ranges.items():
        if name not in point:
            raise ProtocolError(f"the point lacks {name!r}")
        out.append(_unit(lo, hi, min(max(float(point[name]), lo), hi)))
    return np.clip(np.array(out, dtype=np.float64), 0.0, 1.0)


def _from_unit(spec: OptimizeSpec, x: np.ndarray) -> dict[str, float]:
    return {name: _value(lo, hi, v) for (name, (lo, hi)), v in zip(spec.ranges.items(), x)}


def _masses(spec: OptimizeSpec, point: Mapping[str, float]) -> dict[str, Any]:
    return spec.mass(dict(point)).model_dump(mode="json")


def _surface(spec: OptimizeSpec, model: engine.Model, rec_x: np.ndarray) -> Surface | None:
    names = list(spec.ranges)
    if len(names) < 2:
        return None
    order = np.argsort(model.length_scales, kind="stable")
    ix, iy = sorted(int(i) for i in order[:2])
    # evenly spaced in the parameters' own units (a map reads them on linear axes)
    (xlo, xhi), (ylo, yhi) = spec.ranges[names[ix]], spec.ranges[names[iy]]
    xs = np.linspace(xlo, xhi, SURFACE_POINTS)
    ys = np.linspace(ylo, yhi, SURFACE_POINTS)
    ux = np.clip([_unit(xlo, xhi, v) for v in xs], 0.0, 1.0)
    uy = np.clip([_unit(ylo, yhi, v) for v in ys], 0.0, 1.0)
    gx, gy = np.meshgrid(ux, uy)
    pts = np.tile(rec_x, (gx.size, 1))
    pts[:, ix], pts[:, iy] = gx.ravel(), gy.ravel()
    mean, sd = model.predict(pts)
    shape = (SURFACE_POINTS, SURFACE_POINTS)
    return Surface(
        x=names[ix],
        y=names[iy],
        xs=[float(v) for v in xs],
        ys=[float(v) for v in ys],
        mean=mean.reshape(shape).tolist(),
        sd=sd.reshape(shape).tolist(),
    )


def _box(protocol: Protocol, box: str) -> str:
    if box not in {b.name for b in protocol.box_sizes}:
        raise ProtocolError(f"no box size {box!r} in this protocol")
    return box


def optimize_run(
    protocol: Protocol,
    box: str,
    *,
    session_seed: int,
    trials: Sequence[OptimizeTrial],
    faulted: Sequence[Mapping[str, float]] = (),
) -> OptimizeRun:
    """Replay one box size's search: the model of its counted trials and what comes next.

    Parameters
    ----------
    protocol : Protocol
        With ``optimize``.
    box : str
        A box size's name.
    session_seed : int
        The session's seed.
    trials : sequence of OptimizeTrial
        The box size's counted search trials (completed and not faulted; for a re-run
        slot its completed attempt only), in slot order.
    faulted : sequence of mapping
        The points of the box size's search trials that faulted the rig, in slot
        order. They count against no budget and are not among the observations; the
        model takes each as bad as the worst counted trial, and no proposal or
        recommendation comes within ``app.procedures.optimize.AVOID_RADIUS`` (unit-cube
        units) of one, so a faulting setting is not tried again.

    Returns
    -------
    OptimizeRun
        The same arguments always give the same run.

    Raises
    ------
    ProtocolError
        No optimize section, an unknown box, more trials than the budget, or a trial
        without a weighted rating or metric.
    """
    spec = _spec(protocol)
    _box(protocol, box)
    if len(trials) > spec.budget:
        raise ProtocolError(f"box size {box!r} has {len(trials)} search trials, more than the budget ({spec.budget})")
    seed = derive_optimize_seed(session_seed, box)
    names = list(spec.ranges)
    d = len(names)
    x = np.array([_to_unit(spec, t.point) for t in trials], dtype=np.float64).reshape(len(trials), d)
    y = np.array([objective_value(spec, t.answers, t.metrics) for t in trials], dtype=np.float64)
    observations = [({k: float(v) for k, v in t.point.items()}, float(v)) for t, v in zip(trials, y)]
    avoid = np.array([_to_unit(spec, p) for p in faulted], dtype=np.float64).reshape(len(faulted), d)
    model = None
    if len(trials) >= 2:
        # a faulted setting enters the model as bad as the worst trial, so the search
        # leaves a region that faults instead of probing it point by point
        x_fit = np.vstack([x, avoid])
        y_fit = np.concatenate([y, np.full(len(avoid), float(y.min()))])
        model = engine.fit_model(x_fit, y_fit, seed=seed)
    recommended = surface = None
    scales: dict[str, float] = {}
    if model is not None:
        rec_x, mean, sd, interval = engine.recommend(model, x, seed=seed, avoid=avoid)
        point = _from_unit(spec, rec_x)
        bounds = {
            name: (_value(lo, hi, float(a)), _value(lo, hi, float(b)))
            for (name, (lo, hi)), (a, b) in zip(spec.ranges.items(), interval)
        }
        recommended = Recommendation(point=point, predicted=mean, predicted_sd=sd, interval=bounds)
        surface = _surface(spec, model, rec_x)
        scales = {name: float(s) for name, s in zip(names, model.length_scales)}
    finished = len(trials) >= spec.budget
    following = None
    if not finished:
        proposal = engine.propose(x, y, seed=seed, index=len(trials), n_initial=spec.initial, model=model, avoid=avoid)
        point = _from_unit(spec, proposal.x)
        following = OptimizeStimulus(
            box=box,
            phase="search",
            proposal=len(trials),
            arm=None,
            law=spec.law,
            point=point,
            masses=_masses(spec, point),
            predicted=proposal.predicted,
            predicted_sd=proposal.predicted_sd,
        )
    return OptimizeRun(
        box=box,
        budget=spec.budget,
        observations=observations,
        next=following,
        recommended=recommended,
        surface=surface,
        finished=finished,
        seed=seed,
        length_scales=scales,
    )


def confirm_stimulus(protocol: Protocol, run: OptimizeRun, arm: str) -> OptimizeStimulus:
    """What a confirmation trial presents: the recommendation, or the fixed mass condition.

    Parameters
    ----------
    protocol : Protocol
        With ``optimize``.
    run : OptimizeRun
        The box size's finished search (:func:`optimize_run` of all its counted trials).
    arm : {"recommended", "fixed"}
        ``"recommended"`` for a slot of ``optimize-best|size=<box>``, ``"fixed"`` for a
        slot of the ``compare_with`` condition.

    Returns
    -------
    OptimizeStimulus
        ``phase="confirm"``, ``proposal=None``.

    Raises
    ------
    ProtocolError
        No optimize section, an unknown arm, or no recommendation yet.
    """
    spec = _spec(protocol)
    if arm == "recommended":
        if run.recommended is None:
            raise ProtocolError(f"box size {run.box!r} has no recommendation yet (fewer than two counted trials)")
        rec = run.recommended
        return OptimizeStimulus(
            box=run.box,
            phase="confirm",
            proposal=None,
            arm="recommended",
            law=spec.law,
            point=dict(rec.point),
            masses=_masses(spec, rec.point),
            predicted=rec.predicted,
            predicted_sd=rec.predicted_sd,
        )
    if arm == "fixed":
        fixed = protocol.compare_with
        assert fixed is not None
        return OptimizeStimulus(
            box=run.box,
            phase="confirm",
            proposal=None,
            arm="fixed",
            law=fixed.kind,
            point={},
            masses=fixed.model_dump(mode="json"),
        )
    raise ProtocolError(f"arm must be 'recommended' or 'fixed', not {arm!r}")
