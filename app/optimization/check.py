"""The optimizer against random search and the chapter's grid on virtual subjects (``assistlab optimize-check``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize
from scipy.stats import qmc

from app.optimization.virtual import simulate_setting, true_objective, virtual_trial
from app.protocols import OptimizeTrial, Protocol, objective_value, optimize_run
from sim_backend import Box, VirtualSubject

__all__ = ["CHAPTER_GRID", "MAX_FAULTS", "SubjectResult", "CheckResult", "run_check", "virtual_search"]

#: The chapter's Experiment-1 mass sets (m1, m2), kg: the grid baseline.
CHAPTER_GRID: tuple[tuple[float, float], ...] = tuple(
    (m1, m2) for m1 in (0.5, 1.0, 1.5, 2.0) for m2 in (0.03, 0.06, 0.09)
)
#: Sobol points the true optimum is searched from (before a local refinement).
OPTIMUM_POINTS = 256
#: A virtual search gives up after this many faults per trial of its budget.
MAX_FAULTS = 2


@dataclass(frozen=True)
class SubjectResult:
    """One virtual subject's searches.

    Attributes
    ----------
    subject : int
        The virtual subject's seed.
    recommended : dict of str to float
        The optimizer's recommendation.
    optimum : dict of str to float
        The subject's true optimum over the search space.
    regret : float
        ``(f(optimum) - f(recommended)) / (f(optimum) - f(worst))``: 0 at the optimum,
        1 at the worst setting of the space (f the true objective).
    within_10pct : bool
        ``regret <= 0.1``.
    random_regret, grid_regret : float
        The same for random search and the chapter's grid on the same budget.
    """

    subject: int
    recommended: dict[str, float]
    optimum: dict[str, float]
    regret: float
    within_10pct: bool
    random_regret: float
    grid_regret: float

    def to_dict(self) -> dict:
        """JSON-able form (``subject, recommended, optimum, regret, within_10pct`` and the baselines).

        Returns
        -------
        dict
        """
        return {
            "subject": self.subject,
            "recommended": self.recommended,
            "optimum": self.optimum,
            "regret": self.regret,
            "within_10pct": self.within_10pct,
            "random_regret": self.random_regret,
            "grid_regret": self.grid_regret,
        }


@dataclass(frozen=True)
class CheckResult:
    """All subjects and the mean regret of each method.

    Attributes
    ----------
    subjects : list of SubjectResult
    mean_regret : dict of str to float
        ``optimizer``, ``random``, ``grid``.
    within_10pct : float
        Share of subjects whose recommendation is within 10 %.
    box, budget, seed
        What was run.
    """

    subjects: list[SubjectResult]
    mean_regret: dict[str, float]
    within_10pct: float
    box: str
    budget: int
    seed: int

    @property
    def target_met(self) -> bool:
        """Within 10 % for at least 80 % of subjects, and the lowest mean regret of the three."""
        m = self.mean_regret
        return self.within_10pct >= 0.8 and m["optimizer"] < m["random"] and m["optimizer"] < m["grid"]

    def to_dict(self) -> dict:
        """The ``--json`` form.

        Returns
        -------
        dict
            ``{"subjects": [...], "mean_regret": {...}, "within_10pct", "target_met", "box", "budget", "seed"}``.
        """
        return {
            "subjects": [s.to_dict() for s in self.subjects],
            "mean_regret": self.mean_regret,
            "within_10pct": self.within_10pct,
            "target_met": self.target_met,
            "box": self.box,
            "budget": self.budget,
            "seed": self.seed,
        }


def _rng(seed: int, *words: int) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), *words])))


def _true_optimum(
    f, ranges: dict[str, tuple[float, float]], seed: int, n_points: int = OPTIMUM_POINTS
) -> tuple[dict[str, float], float, float]:
    """The best and worst true objective over the space: Sobol points, then Nelder-Mead from the best."""
    names = list(ranges)
    lo = np.array([r[0] for r in ranges.values()])
    hi = np.array([r[1] for r in ranges.values()])

    def at(u: np.ndarray) -> float:
        u = np.clip(u, 0.0, 1.0)
        return f(dict(zip(names, (lo + u * (hi - lo)).tolist())))

    pts = qmc.Sobol(d=len(names), scramble=True, rng=_rng(seed, 7)).random(n_points)
    values = np.array([at(u) for u in pts])
    best = pts[int(np.argmax(values))]
    res = minimize(lambda u: -at(u), best, method="Nelder-Mead", options={"xatol": 1e-3, "fatol": 1e-5, "maxfev": 60})
    u = np.clip(res.x, 0.0, 1.0)
    top = max(float(-res.fun), float(values.max()))
    if top > float(-res.fun):
        u = best
    point = dict(zip(names, (lo + u * (hi - lo)).tolist()))
    return point, top, float(values.min())


def _best_observed(spec, trials: list[OptimizeTrial]) -> dict[str, float]:
    """The point with the best mean observed objective (ties: the first tried)."""
    sums: dict[tuple, list[float]] = {}
    order: list[tuple] = []
    for t in trials:
        key = tuple(sorted(t.point.items()))
        if key not in sums:
            sums[key] = []
            order.append(key)
        sums[key].append(objective_value(spec, t.answers, t.metrics))
    best = max(order, key=lambda k: np.mean(sums[k]))
    return dict(best)


def virtual_search(
    person: VirtualSubject, protocol: Protocol, box: str, *, session_seed: int, rng: np.random.Generator
) -> tuple[list[OptimizeTrial], list[dict[str, float]]]:
    """The optimize protocol's search of one box size on a virtual subject, as a session runs it.

    Each proposal of :func:`app.protocols.optimize_run` is tried; a setting that faults
    the simulated rig is no counted trial but is passed back as ``faulted`` (the search
    then proposes elsewhere), so the search ends after ``budget`` completed trials.

    Parameters
    ----------
    person : VirtualSubject
        With the box of the search.
    protocol : Protocol
        With ``optimize``.
    box : str
        The box size's name.
    session_seed : int
    rng : numpy.random.Generator
        The trials' randomness.

    Returns
    -------
    (trials, faulted)
        The completed trials and the faulted points, each in the order tried.

    Raises
    ------
    ValueError
        More faults than :data:`MAX_FAULTS` times the budget (a space that barely renders).
    """
    spec = protocol.optimize
    assert spec is not None
    trials: list[OptimizeTrial] = []
    faulted: list[dict[str, float]] = []
    while len(trials) < spec.budget:
        run = optimize_run(protocol, box, session_seed=session_seed, trials=trials, faulted=faulted)
        point = run.next.point
        result, _, _ = simulate_setting(person, protocol, point)
        if result.fault is not None:
            faulted.append(point)
            if len(faulted) > MAX_FAULTS * spec.budget:
                raise ValueError(f"the search faulted the rig {len(faulted)} times: the space barely renders")
            continue
        trials.append(virtual_trial(person, protocol, point, rng=rng))
    return trials, faulted


def _grid_points(protocol: Protocol, budget: int) -> list[dict[str, float]]:
    spec = protocol.optimize
    ranges = spec.ranges
    pts = []
    for m1, m2 in CHAPTER_GRID:
        p = {"m1": m1, "m2": m2}
        pts.append({k: float(np.clip(v, *ranges[k])) for k, v in p.items() if k in ranges})
    return [pts[i % len(pts)] for i in range(budget)]


def run_check(
    protocol: Protocol,
    *,
    subjects: int = 20,
    budget: int = 20,
    seed: int = 0,
    box: str | None = None,
    optimum_points: int = OPTIMUM_POINTS,
) -> CheckResult:
    """Run the optimize protocol's search on virtual subjects, beside random search and the chapter's grid.

    Each subject (``VirtualSubject(seed * 100_000 + i)``) answers every trial as in a
    dry run (noisy, rounded ratings; deterministic metrics). The optimizer is
    :func:`app.protocols.optimize_run`, trial after trial; random search tries
    ``budget`` uniform points and keeps the best observed; the grid tries the chapter's
    12 mass sets (clipped to the space) round-robin and keeps the best mean observed.
    Each recommendation is scored by :func:`true_objective`; regret is normalized by
    the subject's best and worst true objective over the space.

    Parameters
    ----------
    protocol : Protocol
        With ``optimize`` (the grid baseline needs ``law="constant"``).
    subjects : int
        Virtual subjects.
    budget : int
        Search trials (replaces the protocol's).
    seed : int
        Seed of the subjects and of the searches.
    box : str, optional
        The box size searched (default: the first of the protocol).
    optimum_points : int
        Sobol points the true optimum and the worst setting are searched over (a
        power of two), before the optimum's Nelder-Mead refinement.

    Returns
    -------
    CheckResult
    """
    spec = protocol.optimize
    if spec is None:
        raise ValueError("the protocol has no optimize section")
    data = protocol.model_dump(mode="json")
    data["optimize"]["budget"] = budget
    data["optimize"]["initial"] = min(spec.initial, budget - 1)
    protocol = Protocol.model_validate(data)
    spec = protocol.optimize
    box = box or protocol.box_sizes[0].name
    size = next(b for b in protocol.box_sizes if b.name == box)
    ranges = spec.ranges
    results = []
    for i in range(subjects):
        subject_seed = seed * 100_000 + i
        person = VirtualSubject(subject_seed, Box(size.name, size.length_cm, size.width_cm, size.height_cm))

        def f(point, person=person):
            return true_objective(person, protocol, box, point)

        optimum, top, worst = _true_optimum(f, ranges, subject_seed, optimum_points)
        span = max(top - worst, 1e-12)

        def regret(point, f=f, top=top, span=span):
            return float(max(0.0, top - f(point)) / span)

        # the optimizer
        trials, faulted = virtual_search(person, protocol, box, session_seed=subject_seed, rng=_rng(subject_seed, 1))
        run = optimize_run(protocol, box, session_seed=subject_seed, trials=trials, faulted=faulted)
        recommended = run.recommended.point
        # random search
        rng_r = _rng(subject_seed, 2)
        random_trials = []
        for _ in range(budget):
            u = rng_r.random(len(ranges))
            point = {k: lo + v * (hi - lo) for (k, (lo, hi)), v in zip(ranges.items(), u)}
            random_trials.append(virtual_trial(person, protocol, point, rng=rng_r))
        # the chapter's grid
        rng_g = _rng(subject_seed, 3)
        grid_trials = [virtual_trial(person, protocol, p, rng=rng_g) for p in _grid_points(protocol, budget)]
        r = regret(recommended)
        results.append(
            SubjectResult(
                subject=subject_seed,
                recommended=recommended,
                optimum=optimum,
                regret=r,
                within_10pct=r <= 0.1,
                random_regret=regret(_best_observed(spec, random_trials)),
                grid_regret=regret(_best_observed(spec, grid_trials)),
            )
        )
    mean = {
        "optimizer": float(np.mean([s.regret for s in results])),
        "random": float(np.mean([s.random_regret for s in results])),
        "grid": float(np.mean([s.grid_regret for s in results])),
    }
    share = float(np.mean([s.within_10pct for s in results]))
    return CheckResult(results, mean, share, box, budget, seed)
