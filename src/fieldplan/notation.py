"""Notation and array shapes, stated once for the whole package.

The symbols follow the reference paper (Trajectory Optimization for Distributed
Manipulation by Shaping a Physical Field):

=====  ==============================================================
``M``  number of manipulated objects (balls, particles)
``D``  dimension of the workspace, 2 (planar) or 3
``A``  number of actuators (coils, electrodes, transducers)
``N``  number of knot points of the time grid, ``N = floor(T/h) + 1``
``h``  time step of the grid (equal to the tracking loop sample time ``Ts``)
=====  ==============================================================

Array shapes used everywhere (all SI units: m, s, N):

- ``states (N, M, 2D)``: per object ``x, vx, y, vy`` (and ``z, vz`` when ``D = 3``),
  the state ordering of paper eq. (15).
- ``positions (N, M, D)``: ``x, y`` (``z``), i.e. ``states[..., 0::2]``.
- ``velocities (N, M, D)``: ``states[..., 1::2]``.
- ``forces (N-1, M, D)``: the force acting on each object over each step (``u`` in the paper).
- ``commands (N-1, A)``: actuator commands ``v`` held over each step, in the order of
  ``actuators (A, D)`` (the actuator positions).
- ``times (N,)``: knot times, ``times[n] = n h``.

A single object's state vector of length ``2D`` is interleaved (position, velocity) per axis,
exactly as paper eq. (15): ``[x, vx, y, vy]``.
"""

from __future__ import annotations

import numpy as np

#: Allowed workspace dimensions.
DIMENSIONS = (2, 3)


def state_size(dim: int) -> int:
    """Length ``2D`` of one object's state vector."""
    return 2 * dim


def positions_of(states: np.ndarray) -> np.ndarray:
    """Return the positions ``(..., D)`` of interleaved states ``(..., 2D)``."""
    return np.asarray(states)[..., 0::2]


def velocities_of(states: np.ndarray) -> np.ndarray:
    """Return the velocities ``(..., D)`` of interleaved states ``(..., 2D)``."""
    return np.asarray(states)[..., 1::2]


def interleave(positions: np.ndarray, velocities: np.ndarray) -> np.ndarray:
    """Build interleaved states ``(..., 2D)`` from positions and velocities ``(..., D)``."""
    positions = np.asarray(positions, dtype=float)
    velocities = np.asarray(velocities, dtype=float)
    out = np.empty(positions.shape[:-1] + (2 * positions.shape[-1],))
    out[..., 0::2] = positions
    out[..., 1::2] = velocities
    return out


def pair_indices(m: int) -> list[tuple[int, int]]:
    """All object pairs ``(k, l)`` with ``k > l`` (paper eq. 25), ``M (M - 1) / 2`` of them."""
    return [(k, i) for k in range(m) for i in range(k)]
