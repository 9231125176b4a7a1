"""Actuator arrays: where the actuators are and what commands they accept."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class ActuatorArray:
    """A set of actuators at fixed positions.

    Attributes
    ----------
    positions
        ``(A, D)`` actuator positions, m, in the order used by every ``commands`` array.
    lower, upper
        Command bounds shared by all actuators (paper eq. 22: ``0 <= v <= 1``).
    """

    positions: np.ndarray
    lower: float = 0.0
    upper: float = 1.0

    @classmethod
    def grid(
        cls,
        nx: int,
        ny: int,
        pitch: float,
        origin: tuple[float, ...] = (0.0, 0.0),
        bounds: tuple[float, float] = (0.0, 1.0),
    ) -> ActuatorArray:
        """A rectangular grid: actuator ``(i, j)`` at ``origin + (i pitch, j pitch)``.

        Actuators are ordered with ``i`` (along x) varying slowest: index ``i * ny + j``.
        In 3D the actuators lie in the plane ``z = origin[2]``.
        """
        i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
        xy = np.stack([i.ravel(), j.ravel()], axis=1) * pitch
        pos = np.zeros((nx * ny, len(origin)))
        pos[:, :2] = xy
        pos += np.asarray(origin, dtype=float)[None, :]
        pos.setflags(write=False)
        return cls(positions=pos, lower=float(bounds[0]), upper=float(bounds[1]))

    @classmethod
    def from_positions(
        cls, positions: Any, bounds: tuple[float, float] = (0.0, 1.0)
    ) -> ActuatorArray:
        """Any layout: actuators at the given ``(A, D)`` positions, in that order."""
        pos = np.array(positions, dtype=float)
        if pos.ndim != 2 or pos.shape[0] < 1:
            raise ValueError("actuator positions must be a non-empty list of points")
        pos.setflags(write=False)
        return cls(positions=pos, lower=float(bounds[0]), upper=float(bounds[1]))

    @classmethod
    def hexagonal(
        cls,
        rows: int,
        cols: int,
        pitch: float,
        origin: tuple[float, float] = (0.0, 0.0),
        bounds: tuple[float, float] = (0.0, 1.0),
    ) -> ActuatorArray:
        """A hexagonal layout: rows ``pitch * sqrt(3) / 2`` apart, every other row shifted
        by half a pitch."""
        pts = []
        for r in range(rows):
            for c in range(cols):
                pts.append((origin[0] + (c + 0.5 * (r % 2)) * pitch,
                            origin[1] + r * pitch * np.sqrt(3.0) / 2.0))
        return cls.from_positions(pts, bounds)

    def spacing(self) -> float:
        """Median distance from an actuator to its nearest neighbour, m."""
        pos = self.positions
        if len(pos) < 2:
            return 1.0
        d = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=2)
        np.fill_diagonal(d, np.inf)
        return float(np.median(d.min(axis=1)))

    @property
    def count(self) -> int:
        """Number of actuators ``A``."""
        return int(self.positions.shape[0])
