"""The chapter's boxes (the power-assisted objects) and their volumes."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Box", "BOXES"]


@dataclass(frozen=True)
class Box:
    """A power-assisted object's box.

    Parameters
    ----------
    name : str
        Label, e.g. ``"large"``.
    length_cm, width_cm, height_cm : float
        Outer dimensions, cm (all > 0).
    """

    name: str
    length_cm: float
    width_cm: float
    height_cm: float

    def __post_init__(self) -> None:
        for f in ("length_cm", "width_cm", "height_cm"):
            if not getattr(self, f) > 0:
                raise ValueError(f"{f} must be > 0")

    @property
    def volume_m3(self) -> float:
        """Volume, m^3."""
        return self.length_cm * self.width_cm * self.height_cm * 1e-6


#: The chapter's boxes.
BOXES = {
    "large": Box("large", 16.0, 6.0, 5.0),
    "medium": Box("medium", 12.0, 6.0, 5.0),
    "small": Box("small", 8.6, 6.0, 5.0),
}
