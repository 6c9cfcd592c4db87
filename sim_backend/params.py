"""Rig parameters, mass laws and the stability region of the sampled servo loop."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "AssistParams",
    "ConstantMass",
    "ExponentialMass",
    "MassLaw",
    "law_from_dict",
    "loop_spectral_radius",
    "stability_report",
    "RK4_REAL_AXIS_LIMIT",
]

#: Largest h*lambda for which classical RK4 is stable on the negative real axis
#: (root of |1 - z + z^2/2 - z^3/6 + z^4/24| = 1).
RK4_REAL_AXIS_LIMIT = 2.785293563405282


def _positive(name: str, value: float) -> None:
    if not (isinstance(value, (int, float, np.floating, np.integer)) and math.isfinite(value)):
        raise ValueError(f"{name} must be a finite number")
    if value <= 0:
        raise ValueError(f"{name} must be > 0")


def _nonnegative(name: str, value: float) -> None:
    if not (isinstance(value, (int, float, np.floating, np.integer)) and math.isfinite(value)):
        raise ValueError(f"{name} must be a finite number")
    if value < 0:
        raise ValueError(f"{name} must be >= 0")


@dataclass(frozen=True)
class AssistParams:
    """Parameters of the power-assist rig model (docs/model.md).

    Parameters
    ----------
    m2 : float, default 0.03
        Mass forming the "gravitational" (resistive) force, kg. Must be > 0.
    gain : float, default 50.0
        Position gain G of the velocity command, Eq. 6, 1/s. Must be > 0.
    servo_tau : float, default 0.01
        Time constant of the velocity-mode servo, s. Must be > 0.
    mu : float, default 1.0
        Resistance coefficient; the resistance is ``mu * m2 * g``. Must be >= 0.
    v_eps : float, default 1e-3
        Velocity scale of the tanh-smoothed resistance, m/s. Must be > 0.
    g : float, default 9.81
        Gravitational acceleration, m/s^2. Must be > 0.
    dt : float, default 1e-3
        Controller sample period, s. Must be > 0.
    stroke : float, default 0.3
        Slider travel limit, m: a run whose ``|x|`` exceeds it faults. Must be > 0.

    Raises
    ------
    ValueError
        If a field breaks its rule; the message names the field and the rule,
        e.g. ``"m2 must be > 0"``.

    Examples
    --------
    >>> AssistParams(m2=0.06).resistance
    0.5886
    """

    m2: float = 0.03
    gain: float = 50.0
    servo_tau: float = 0.01
    mu: float = 1.0
    v_eps: float = 1e-3
    g: float = 9.81
    dt: float = 1e-3
    stroke: float = 0.3

    def __post_init__(self) -> None:
        for name in ("m2", "gain", "servo_tau", "v_eps", "g", "dt", "stroke"):
            _positive(name, getattr(self, name))
        _nonnegative("mu", self.mu)

    @property
    def resistance(self) -> float:
        """Size of the resistive force ``mu * m2 * g``, N."""
        return self.mu * self.m2 * self.g

    def to_dict(self) -> dict[str, float]:
        """Return the parameters as a JSON-friendly dict.

        Returns
        -------
        dict
            Field name to value.
        """
        return {k: float(getattr(self, k)) for k in self.__dataclass_fields__}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> AssistParams:
        """Build parameters from :meth:`to_dict` output.

        Parameters
        ----------
        data : mapping
            Field name to value; missing fields take their defaults.

        Returns
        -------
        AssistParams
            The validated parameters.
        """
        return cls(**{k: float(v) for k, v in data.items()})

    def vector(self) -> np.ndarray:
        """Pack the parameters for the compiled kernel.

        Returns
        -------
        numpy.ndarray
            ``[dt, gain, servo_tau, mu, m2, g, v_eps, stroke, 1/servo_tau, 1/v_eps,
            mu*m2*g]`` as float64.
        """
        return np.array(
            [
                self.dt,
                self.gain,
                self.servo_tau,
                self.mu,
                self.m2,
                self.g,
                self.v_eps,
                self.stroke,
                1.0 / self.servo_tau,
                1.0 / self.v_eps,
                self.mu * self.m2 * self.g,
            ],
            dtype=np.float64,
        )


@dataclass(frozen=True)
class ConstantMass:
    """Constant inertial mass m1 (Experiment 1).

    Parameters
    ----------
    m1 : float
        Inertial mass, kg. Must be > 0.

    Raises
    ------
    ValueError
        If ``m1 <= 0`` ("m1 must be > 0").
    """

    m1: float

    def __post_init__(self) -> None:
        _positive("m1", self.m1)

    @property
    def min_m1(self) -> float:
        """Smallest m1 the law can take, kg."""
        return float(self.m1)

    def to_dict(self) -> dict[str, Any]:
        """Return the law as a JSON-friendly dict.

        Returns
        -------
        dict
            ``{"kind": "constant", "m1": ...}``.
        """
        return {"kind": "constant", "m1": float(self.m1)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ConstantMass:
        """Build the law from :meth:`to_dict` output.

        Parameters
        ----------
        data : mapping
            ``{"kind": "constant", "m1": ...}``.

        Returns
        -------
        ConstantMass
            The law.
        """
        if data.get("kind", "constant") != "constant":
            raise ValueError(f"kind must be 'constant', got {data.get('kind')!r}")
        return cls(m1=float(data["m1"]))

    def vector(self) -> np.ndarray:
        """Pack the law for the compiled kernel.

        Returns
        -------
        numpy.ndarray
            ``[0, m1, 0, 0, 0, 1/m1]`` as float64.
        """
        return np.array([0.0, self.m1, 0.0, 0.0, 0.0, 1.0 / self.m1], dtype=np.float64)


@dataclass(frozen=True)
class ExponentialMass:
    """The novel control (Experiment 2, Eq. 7-8): m1 declines once the command moves.

    ``m1 = final + amplitude`` until the first sample k with ``|vc_k| > threshold``
    (``t_on = t_k``); from that step on, including its own RK4 stages,
    ``m1(t) = final + amplitude * exp(-rate * (t - t_on))``.

    Parameters
    ----------
    final : float
        Asymptotic inertial mass, kg. Must be > 0.
    amplitude : float
        Extra mass at the start, kg. Must be >= 0.
    rate : float
        Decay rate, 1/s. Must be >= 0.
    threshold : float, default 0.01
        Commanded speed that triggers the decay, m/s. Must be >= 0.

    Raises
    ------
    ValueError
        If a field breaks its rule, e.g. "final must be > 0".
    """

    final: float
    amplitude: float
    rate: float
    threshold: float = 0.01

    def __post_init__(self) -> None:
        _positive("final", self.final)
        _nonnegative("amplitude", self.amplitude)
        _nonnegative("rate", self.rate)
        _nonnegative("threshold", self.threshold)

    @property
    def min_m1(self) -> float:
        """Smallest m1 the law can take (``final``), kg."""
        return float(self.final)

    def m1(self, t: float | np.ndarray, t_on: float | None) -> float | np.ndarray:
        """Evaluate the law.

        Parameters
        ----------
        t : float or numpy.ndarray
            Time, s.
        t_on : float or None
            Trigger time, or None before the trigger.

        Returns
        -------
        float or numpy.ndarray
            m1 at ``t``, kg.
        """
        t_arr = np.asarray(t, dtype=np.float64)
        if t_on is None:
            val = np.full_like(t_arr, self.final + self.amplitude)
        else:
            val = self.final + self.amplitude * np.exp(-self.rate * (t_arr - t_on))
        return float(val) if val.ndim == 0 else val

    def to_dict(self) -> dict[str, Any]:
        """Return the law as a JSON-friendly dict.

        Returns
        -------
        dict
            ``{"kind": "exponential", "final", "amplitude", "rate", "threshold"}``.
        """
        return {
            "kind": "exponential",
            "final": float(self.final),
            "amplitude": float(self.amplitude),
            "rate": float(self.rate),
            "threshold": float(self.threshold),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ExponentialMass:
        """Build the law from :meth:`to_dict` output.

        Parameters
        ----------
        data : mapping
            ``{"kind": "exponential", "final": .., "amplitude": .., "rate": .., "threshold": ..}``.

        Returns
        -------
        ExponentialMass
            The law.
        """
        if data.get("kind", "exponential") != "exponential":
            raise ValueError(f"kind must be 'exponential', got {data.get('kind')!r}")
        return cls(
            final=float(data["final"]),
            amplitude=float(data["amplitude"]),
            rate=float(data["rate"]),
            threshold=float(data.get("threshold", 0.01)),
        )

    def vector(self) -> np.ndarray:
        """Pack the law for the compiled kernel.

        Returns
        -------
        numpy.ndarray
            ``[1, final, amplitude, rate, threshold, 0]`` as float64.
        """
        return np.array([1.0, self.final, self.amplitude, self.rate, self.threshold, 0.0], dtype=np.float64)


MassLaw = ConstantMass | ExponentialMass


def law_from_dict(data: Mapping[str, Any]) -> MassLaw:
    """Rebuild a mass law stored with ``to_dict()``.

    Parameters
    ----------
    data : mapping
        ``{"kind": "constant", ...}`` or ``{"kind": "exponential", ...}``.

    Returns
    -------
    ConstantMass or ExponentialMass
        The law.

    Raises
    ------
    ValueError
        If ``kind`` is unknown.
    """
    kind = data.get("kind")
    if kind == "constant":
        return ConstantMass.from_dict(data)
    if kind == "exponential":
        return ExponentialMass.from_dict(data)
    raise ValueError(f"kind must be 'constant' or 'exponential', got {kind!r}")


def _rk4_poly(z: np.ndarray) -> np.ndarray:
    return np.eye(z.shape[0]) + z + z @ z / 2 + z @ z @ z / 6 + z @ z @ z @ z / 24


def loop_spectral_radius(gain: float, servo_tau: float, dt: float) -> float:
    """Spectral radius of one sample of the servo position loop.

    The loop is Eq. 6 with the command held over the step and the first-order servo
    advanced by RK4: ``vc_k = -G x_k`` (desired state frozen), then
    ``(x, v)_{k+1} = P (x, v)_k + q vc_k`` with ``P = R(hM)`` the RK4 polynomial of the
    servo matrix ``M = [[0, 1], [0, -1/tau]]`` and ``q = h (I + hM/2 + (hM)^2/6 +
    (hM)^3/24) [0, 1/tau]``. The loop is stable iff the result is < 1.

    Parameters
    ----------
    gain : float
        Position gain G, 1/s.
    servo_tau : float
        Servo time constant, s.
    dt : float
        Sample period, s.

    Returns
    -------
    float
        Largest eigenvalue modulus of ``P - G q [1, 0]``.
    """
    h = float(dt)
    m = np.array([[0.0, 1.0], [0.0, -1.0 / servo_tau]])
    z = h * m
    p = _rk4_poly(z)
    b = np.array([0.0, 1.0 / servo_tau])
    q = h * (np.eye(2) + z / 2 + z @ z / 6 + z @ z @ z / 24) @ b
    a = p - gain * np.outer(q, [1.0, 0.0])
    return float(np.max(np.abs(np.linalg.eigvals(a))))


def stability_report(params: AssistParams, law: MassLaw | None = None) -> tuple[bool, str]:
    """Check that ``(params, law)`` lies in the stable region of the sampled model.

    Two conditions (docs/sim_backend.md, "Stable region"):

    1. the servo position loop (G, servo_tau, dt), held command, RK4 servo, has
       spectral radius < 1 (:func:`loop_spectral_radius`). The boundary is
       ``G * dt < 2`` for ``dt << servo_tau`` (the hold's half-sample delay cancels
       the loop damping ``1 / (2 sqrt(G servo_tau))``), rising to 2.5 at
       ``dt = servo_tau`` and 4 at ``dt = 2 servo_tau``, and no G is stable once
       ``dt / servo_tau >= 2.785`` (RK4's own limit); tabulated in the docs;
    2. the linearised resistance around rest, slope ``mu m2 g / (m1 v_eps)``, times
       ``dt`` stays inside RK4's real-axis limit 2.785 for the smallest m1 of the law.

    Parameters
    ----------
    params : AssistParams
        Rig parameters.
    law : ConstantMass or ExponentialMass, optional
        Mass law; condition 2 is skipped without it.

    Returns
    -------
    ok : bool
        True inside the stable region.
    reason : str
        Empty when ``ok``, else which condition fails and by how much.
    """
    rho = loop_spectral_radius(params.gain, params.servo_tau, params.dt)
    if not rho < 1.0:
        return False, (
            f"unstable servo loop: spectral radius {rho:.6g} >= 1 "
            f"(gain*dt={params.gain * params.dt:.4g}, dt/servo_tau={params.dt / params.servo_tau:.4g})"
        )
    if law is not None:
        z = params.dt * params.resistance / (law.min_m1 * params.v_eps)
        if not z < RK4_REAL_AXIS_LIMIT:
            return False, (f"unstable resistance: dt*mu*m2*g/(m1*v_eps)={z:.4g} >= {RK4_REAL_AXIS_LIMIT:.4g}")
    return True, ""
