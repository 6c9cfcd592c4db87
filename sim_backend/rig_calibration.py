"""Rig calibration: the chapter's A/D, counter and D/A blocks as a profile and its arithmetic.

The wire carries raw values (force-sensor volts, encoder counts, command volts); the
controller works in newtons, metres and metres per second. A `RigProfile` holds the
constants, is stored with the experiment and copied into each trial's provenance; a
`Calibration` applies it during one trial, with the tare and counters that belong to
that trial.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

__all__ = ["RigProfile", "Calibration"]


def _finite(name: str, value: float) -> float:
    # A number as JSON gives it: a boolean is not one, nor is a string that looks like one.
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name}: must be a number, got {_shown(value)}") from None
    try:
        value = float(value)
    except OverflowError:  # an integer of hundreds of digits
        raise ValueError(f"{name}: must be a finite number within its physical range") from None
    if not math.isfinite(value):
        raise ValueError(f"{name}: must be finite, got {value!r}")
    return value


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


#: Physical ranges of the profile's numbers, as (smallest, largest) magnitude; a value
#: outside is a typing error, not a rig (a D/A limit of 1e308 V clamps nothing, a gain of
#: 1e-300 N/V turns any reading into zero). Zero stays allowed only where it means
#: something (an offset). Units as in the field names.
RANGES: dict[str, tuple[float, float]] = {
    "force_gain_n_per_v": (1e-3, 1e6),
    "force_offset_v": (0.0, 100.0),
    "metres_per_count": (1e-10, 1e-2),
    "velocity_v_per_mps": (1e-3, 1e4),
    "command_limit_v": (1e-3, 100.0),
}
NAME_MAX_CHARS = 100


def _in_range(name: str, value: float) -> None:
    low, high = RANGES[name]
    magnitude = abs(value)
    if magnitude > high or (magnitude < low and not (low == 0.0 and magnitude == 0.0)):
        raise ValueError(f"{name}: must be between {low:g} and {high:g} in magnitude, got {value:g}")


@dataclass(frozen=True)
class RigProfile:
    """Calibration constants of one rig.

    Parameters
    ----------
    name : str
        Label of the rig (shown in the provenance), non-empty, at most 100 characters,
        no control characters.
    force_gain_n_per_v : float
        Force sensor sensitivity, newtons per volt; magnitude 1e-3..1e6 (its sign fixes
        the direction of a push).
    force_offset_v : float
        Nominal sensor output at zero force, volts. Used only when a trial is not
        tared (``tare_samples == 0``); a tare replaces it. Within ±100.
    metres_per_count : float
        Encoder resolution, metres per count; magnitude 1e-10..1e-2 (the sign fixes
        the direction).
    velocity_v_per_mps : float
        Servo amplifier's velocity-command scale, volts per metre per second;
        magnitude 1e-3..1e4.
    command_limit_v : float
        The D/A's range, ±volts; a command beyond it is clamped (and counted).
        1e-3..100.
    tare_samples : int
        Samples averaged at rest before each trial to find the force offset; 0 skips the
        tare. 0..100000.
    zero_position_at_start : bool
        Take the encoder reading at the trial's first sample as x = 0 (the model starts
        at rest at zero).
    """

    name: str = "default"
    force_gain_n_per_v: float = 10.0
    force_offset_v: float = 0.0
    metres_per_count: float = 1e-6
    velocity_v_per_mps: float = 20.0
    command_limit_v: float = 10.0
    tare_samples: int = 200
    zero_position_at_start: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise ValueError("name: must be a non-empty string")
        if len(self.name) > NAME_MAX_CHARS:
            raise ValueError(f"name: must be at most {NAME_MAX_CHARS} characters")
        if any(ord(ch) < 0x20 or 0x7F <= ord(ch) < 0xA0 for ch in self.name):
            raise ValueError("name: must not contain control characters")
        for f in ("force_gain_n_per_v", "force_offset_v", "metres_per_count", "velocity_v_per_mps", "command_limit_v"):
            object.__setattr__(self, f, _finite(f, getattr(self, f)))
        for f in ("force_gain_n_per_v", "metres_per_count", "velocity_v_per_mps"):
            if getattr(self, f) == 0.0:
                raise ValueError(f"{f}: must be non-zero")
        if self.command_limit_v <= 0.0:
            raise ValueError("command_limit_v: must be > 0")
        for f in RANGES:
            _in_range(f, getattr(self, f))
        if isinstance(self.tare_samples, bool) or not isinstance(self.tare_samples, (int, np.integer)):
            raise ValueError(f"tare_samples: must be an integer, got {self.tare_samples!r}")
        if not 0 <= int(self.tare_samples) <= 100_000:
            raise ValueError("tare_samples: must be in 0..100000")
        object.__setattr__(self, "tare_samples", int(self.tare_samples))
        if not isinstance(self.zero_position_at_start, bool):
            raise ValueError("zero_position_at_start: must be a boolean")

    @property
    def max_speed_mps(self) -> float:
        """The largest commandable speed, m/s (the D/A limit through the servo scale)."""
        return self.command_limit_v / abs(self.velocity_v_per_mps)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (for storage with the experiment and trial provenance).

        Returns
        -------
        dict
            Field name to value.
        """
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RigProfile:
        """Build from `to_dict` output; unknown keys raise ValueError naming them.

        Parameters
        ----------
        data : mapping
            Field name to value; missing fields take their defaults.

        Returns
        -------
        RigProfile
            The validated profile.
        """
        if not isinstance(data, dict):
            raise ValueError("profile: must be a mapping")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"{unknown[0]}: unknown rig profile field")
        return cls(**data)


class Calibration:
    """One trial's conversions between raw wire values and SI units.

    Holds the tare (force offset, volts), the encoder origin (counts) and a count of
    clamped commands. `to_*` go raw → SI (host side); `*_raw` go SI → raw (the
    emulator's side, the inverse calibration).

    Parameters
    ----------
    profile : RigProfile
        The rig's constants.
    """

    def __init__(self, profile: RigProfile):
        self.profile = profile
        self.force_offset_v = profile.force_offset_v
        self.origin_counts = 0
        self.clamped = 0
        self.tared = False

    # --- host side: raw -> SI -------------------------------------------------
    def tare(self, force_volts: Iterable[float]) -> float:
        """Set the force offset to the mean of samples taken at rest; returns it (volts).

        Parameters
        ----------
        force_volts : iterable of float
            Sensor readings at rest, V.

        Returns
        -------
        float
            The offset, V.
        """
        v = np.asarray(list(force_volts), dtype=float)
        if v.size == 0:
            raise ValueError("tare: no samples")
        self.force_offset_v = float(v.mean())
        self.tared = True
        return self.force_offset_v

    def set_origin(self, counts: int) -> None:
        """Take this encoder reading as x = 0.

        Parameters
        ----------
        counts : int
            Encoder reading.

        Returns
        -------
        None
        """
        self.origin_counts = int(counts)

    def force_n(self, volts: float) -> float:
        """Force-sensor volts → newtons (gain × (volts − offset)).

        Parameters
        ----------
        volts : float
            Sensor reading.

        Returns
        -------
        float
            Force, N.
        """
        return self.profile.force_gain_n_per_v * (volts - self.force_offset_v)

    def position_m(self, counts: int) -> float:
        """Encoder counts → metres from the origin.

        Parameters
        ----------
        counts : int
            Encoder reading.

        Returns
        -------
        float
            Position, m.
        """
        return self.profile.metres_per_count * (int(counts) - self.origin_counts)

    def command_v(self, velocity_mps: float) -> float:
        """Commanded m/s → D/A volts, clamped to ±command_limit_v (each clamp counted).

        A non-finite command becomes 0 V and counts as clamped: the D/A must never see it.

        Parameters
        ----------
        velocity_mps : float
            Commanded velocity.

        Returns
        -------
        float
            D/A volts, within ±command_limit_v.
        """
        lim = self.profile.command_limit_v
        volts = velocity_mps * self.profile.velocity_v_per_mps
        if not math.isfinite(volts):
            self.clamped += 1
            return 0.0
        if volts > lim:
            self.clamped += 1
            return lim
        if volts < -lim:
            self.clamped += 1
            return -lim
        return volts

    # --- rig side: SI -> raw (inverse calibration, for the emulator) -----------
    def force_raw(self, newtons: float, sensor_offset_v: float = 0.0) -> float:
        """Newtons → the volts a sensor with the given true offset would put out.

        Parameters
        ----------
        newtons : float
            Force.
        sensor_offset_v : float
            The sensor's true zero, V.

        Returns
        -------
        float
            Sensor volts.
        """
        return newtons / self.profile.force_gain_n_per_v + sensor_offset_v

    def counts_raw(self, metres: float, origin_counts: int = 0) -> int:
        """Metres → the (integer) encoder reading.

        Parameters
        ----------
        metres : float
            Position.
        origin_counts : int
            Reading at zero.

        Returns
        -------
        int
            Encoder reading.
        """
        return int(round(metres / self.profile.metres_per_count)) + int(origin_counts)

    def velocity_mps(self, volts: float) -> float:
        """D/A volts → the velocity the servo amplifier is asked for, m/s.

        Parameters
        ----------
        volts : float
            D/A volts.

        Returns
        -------
        float
            Velocity, m/s.
        """
        return volts / self.profile.velocity_v_per_mps

    def to_dict(self) -> dict[str, Any]:
        """The profile plus what this trial measured (for the trial's provenance).

        Returns
        -------
        dict
            ``{profile, force_offset_v, tared, origin_counts, clamped_commands}``.
        """
        return {
            "profile": self.profile.to_dict(),
            "force_offset_v": self.force_offset_v,
            "tared": self.tared,
            "origin_counts": self.origin_counts,
            "clamped_commands": self.clamped,
        }
