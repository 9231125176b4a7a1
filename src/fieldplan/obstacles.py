"""Static obstacles in the workspace (``[[obstacles]]`` tables of a scenario)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Obstacle:
    """A static obstacle that every object must keep clear of (by its radius + margin).

    Attributes
    ----------
    shape
        ``"disc"`` (a sphere in 3D) or ``"box"`` (axis-aligned).
    center, radius
        For a disc, m.
    lower, upper
        Corners of a box, m.
    """

    shape: str
    center: tuple[float, ...] = ()
    radius: float = 0.0
    lower: tuple[float, ...] = ()
    upper: tuple[float, ...] = ()

    def distance(self, p: np.ndarray) -> np.ndarray:
        """Distance from points ``(..., D)`` to the obstacle's surface (negative inside), m."""
        p = np.asarray(p, dtype=float)
        if self.shape == "disc":
            return np.linalg.norm(p - np.asarray(self.center), axis=-1) - self.radius
        lo, hi = np.asarray(self.lower), np.asarray(self.upper)
        c, half = (lo + hi) / 2, (hi - lo) / 2
        q = np.abs(p - c) - half
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
        inside = np.minimum(np.max(q, axis=-1), 0.0)
        return outside + inside

    def to_dict(self) -> dict[str, Any]:
        """The ``[[obstacles]]`` table."""
        if self.shape == "disc":
            return {"shape": "disc", "center": list(self.center), "radius": self.radius}
        return {"shape": "box", "lower": list(self.lower), "upper": list(self.upper)}
