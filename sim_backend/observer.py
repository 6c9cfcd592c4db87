"""A virtual psychometric observer: answers weight comparisons like a subject with a PSE, a Weber fraction and lapses."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from scipy import special

__all__ = ["PsychometricObserver"]

_Z75 = float(special.ndtri(0.75))
_LN3 = math.log(3.0)


@dataclass
class PsychometricObserver:
    """A seeded observer that compares a comparison stimulus with the standard.

    The comparison (a reference weight, or a rendered m2) at level ``x`` is judged
    heavier than the standard with probability

        P(x) = lapse / 2 + (1 - lapse) F((x - pse + s * order_bias * jnd) / jnd)

    where ``F`` is the cumulative normal (``model="cumnormal"``, scaled so that
    ``F(1) = 0.75``) or the logistic, ``jnd = weber * pse`` unless given, and
    ``s`` is +1 when the comparison comes second in a two-interval trial, -1 when
    first, 0 for a yes/no trial. A lapse is a random answer (heavier or not with equal
    chance), so the function's lower and upper asymptotes are both ``lapse / 2``.

    Parameters
    ----------
    pse : float
        The level that feels as heavy as the standard (kg): for the power-assisted box,
        its perceived weight.
    weber : float, default 0.1
        Weber fraction, JND / PSE (about 0.1 for haptic mass and force).
    lapse : float, default 0.02
        Probability of a random answer, in [0, 1).
    order_bias : float, default 0.0
        Two-interval tasks: how much heavier the second lift feels, in JNDs (a
        negative value favours the first).
    jnd : float, optional
        The JND (kg, the 75 % point minus the 50 % point); overrides ``weber``.
    model : {"cumnormal", "logistic"}, default "cumnormal"
    same_band : float, default 0.0
        Yes/no trials that accept "same": the observer says "same" when the perceived
        difference is within this many JNDs (after the lapse draw).
    seed : int, default 0
        Seed of the observer's ``numpy.random.Generator(PCG64)``.

    Examples
    --------
    >>> obs = PsychometricObserver(pse=0.005, seed=1)
    >>> round(obs.p_heavier(0.0055), 3)
    0.745
    """

    pse: float
    weber: float = 0.1
    lapse: float = 0.02
    order_bias: float = 0.0
    jnd: float | None = None
    model: Literal["cumnormal", "logistic"] = "cumnormal"
    same_band: float = 0.0
    seed: int = 0
    _rng: np.random.Generator = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.pse) and self.pse > 0):
            raise ValueError(f"pse must be a positive number of kg; got {self.pse!r}")
        if self.jnd is None:
            if not self.weber > 0:
                raise ValueError(f"weber must be > 0; got {self.weber!r}")
            self.jnd = self.weber * self.pse
        if not self.jnd > 0:
            raise ValueError(f"jnd must be > 0; got {self.jnd!r}")
        if not 0.0 <= self.lapse < 1.0:
            raise ValueError(f"lapse must lie in [0, 1); got {self.lapse!r}")
        if self.model not in ("cumnormal", "logistic"):
            raise ValueError(f"model must be 'cumnormal' or 'logistic'; got {self.model!r}")
        self._rng = np.random.Generator(np.random.PCG64(self.seed))

    def _sigmoid(self, z: Any) -> Any:
        return special.ndtr(_Z75 * z) if self.model == "cumnormal" else special.expit(_LN3 * z)

    def p_heavier(self, level: float | np.ndarray, interval: int | None = None) -> float | np.ndarray:
        """Probability that the comparison at ``level`` is judged heavier.

        Parameters
        ----------
        level : float or ndarray
            Comparison level (kg).
        interval : {1, 2} or None
            Which lift holds the comparison in a two-interval trial.

        Returns
        -------
        float or ndarray
        """
        shift = {None: 0.0, 1: -1.0, 2: 1.0}[interval] * self.order_bias * self.jnd
        z = (np.asarray(level, dtype=float) - self.pse + shift) / self.jnd
        p = self.lapse / 2.0 + (1.0 - self.lapse) * self._sigmoid(z)
        return float(p) if np.ndim(p) == 0 else p

    def level_at(self, p: float) -> float:
        """The comparison level judged heavier with probability ``p`` (yes/no).

        Parameters
        ----------
        p : float
            Strictly between ``lapse / 2`` and ``1 - lapse / 2``.

        Returns
        -------
        float
        """
        q = (p - self.lapse / 2.0) / (1.0 - self.lapse)
        if not 0.0 < q < 1.0:
            raise ValueError(f"p must lie strictly between {self.lapse / 2} and {1 - self.lapse / 2}")
        z = special.ndtri(q) / _Z75 if self.model == "cumnormal" else special.logit(q) / _LN3
        return float(self.pse + z * self.jnd)

    def answer(self, trial: Any, *, allow_same: bool = False) -> str:
        """Answer one trial in the words of :mod:`app.procedures`.

        Parameters
        ----------
        trial : object
            With ``level`` (kg) and ``interval`` (1, 2 or None), e.g. a procedure's
            :class:`~app.procedures.Trial`.
        allow_same : bool, default False
            Yes/no trials only: "same" is a possible answer.

        Returns
        -------
        str
            Yes/no: the box (the standard) against the reference, ``"heavier"`` or
            ``"lighter"`` (or ``"same"``). Two-interval: ``"first"`` or ``"second"``,
            the lift that felt heavier.
        """
        interval = getattr(trial, "interval", None)
        level = float(trial.level)
        if self._rng.random() < self.lapse:
            comparison = bool(self._rng.random() < 0.5)
        else:
            shift = {None: 0.0, 1: -1.0, 2: 1.0}[interval] * self.order_bias * self.jnd
            z = (level - self.pse + shift) / self.jnd
            # The perceived difference (in JNDs) is z plus noise whose CDF is F.
            noise = self._rng.random()
            threshold = special.ndtri(noise) / _Z75 if self.model == "cumnormal" else special.logit(noise) / _LN3
            if interval is None and allow_same and abs(z - threshold) < self.same_band:
                return "same"
            comparison = bool(z > threshold)
        if interval is None:
            return "lighter" if comparison else "heavier"
        return ("second" if interval == 2 else "first") if comparison else ("first" if interval == 2 else "second")
