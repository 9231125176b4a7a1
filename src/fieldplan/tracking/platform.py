"""The platform the tracker drives: a small :class:`Platform` protocol and a simulator of it.

:class:`SimulatedPlatform` integrates the balls with RK4 at a fine step (1 ms by default)
under the force of the coil commands, held constant over each control period ``Ts`` (the force
is re-evaluated along the path: the *command*, not the force, is what a coil driver holds).
Its field constants may differ from the planner's model, and it adds what the model leaves
out, each a setting of :class:`~fieldplan.tracking.settings.PlantSettings`:

- viscous damping ``-d v`` and rolling resistance ``C_rr m g`` against the motion (the latter
  applied after each fine step as a loss of speed that stops at zero: a ball at rest stays at
  rest until the field beats it);
- camera noise (Gaussian, per axis) and a measurement delay of whole samples;
- ball-ball contact: detected at every fine step when two balls overlap, counted once per
  touch, and resolved as a collision along the line of centres with the coefficient of
  restitution (momentum is conserved, the overlap removed);
- workspace walls: a ball's centre stays one radius inside; the velocity into a wall is set to
  zero (the ball stops there).

Every random draw comes from ``numpy.random.default_rng(seed)``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from ..model import Model, MonopoleField
from ..notation import interleave
from ..scenario import Scenario
from .settings import PlantSettings


@runtime_checkable
class Platform(Protocol):
    """What the tracker needs of a platform, simulated or real.

    Attributes
    ----------
    sample_time
        Control period ``Ts``, s.
    """

    sample_time: float

    def measure(self) -> np.ndarray:
        """The latest camera measurement of every ball's centre, ``(M, D)``, m."""
        ...

    def apply(self, commands: np.ndarray) -> None:
        """Hold the coil commands ``(A,)`` for one control period; return at the next sample."""
        ...


@dataclass(frozen=True)
class Contact:
    """Two balls touching (counted once per touch, at the fine step it began).

    Attributes
    ----------
    time
        s.
    pair
        ``(k, i)`` with ``k > i``.
    speed
        Approach speed along the line of centres, m/s (0 when they met at rest).
    """

    time: float
    pair: tuple[int, int]
    speed: float


class SimulatedPlatform:
    """Balls on a simulated coil array (see the module docstring).

    Parameters
    ----------
    scenario
        The scenario the plan solves: platform, field and balls.
    sample_time
        ``Ts``, s.
    settings
        Plant settings (mismatch, noise, delay, fine step, restitution).
    seed
        Seed of every random draw (per-ball ``c`` spread, camera noise).
    initial_state
        ``(M, 2D)`` true initial state; default: the scenario's starts at their start velocities.

    Attributes
    ----------
    state
        ``(M, 2D)`` true state now.
    time
        s since the start.
    contacts
        Every :class:`Contact` so far.
    wall_hits
        Number of times a ball was stopped by a wall.
    min_clearance
        Smallest surface-to-surface distance of two balls seen at any fine step, m.
    field
        The plant's own field (with the mismatch applied).
    """

    def __init__(
        self,
        scenario: Scenario,
        sample_time: float,
        settings: PlantSettings | None = None,
        seed: int = 0,
        initial_state: np.ndarray | None = None,
        model: Model | None = None,
    ) -> None:
        from ..model import build_model

        self.settings = settings or PlantSettings()
        self.sample_time = float(sample_time)
        self.rng = np.random.default_rng(seed)
        model = model or build_model(scenario)
        mm = self.settings.mismatch
        field = model.field
        if not isinstance(field, MonopoleField):
            raise TypeError("the simulated platform supports the monopole field")
        m = len(scenario.objects)
        spread = 1.0 + mm.c_spread * self.rng.standard_normal(m) if mm.c_spread > 0 else 1.0
        self.field = MonopoleField(
            actuators=field.actuators,
            c=np.asarray(field.c) * (1.0 + mm.c) * np.maximum(spread, 0.1),
            b=np.asarray(field.b) * (1.0 + mm.b),
        )
        self.dim = scenario.dim
        self.radii = scenario.radii()
        self.mass = np.array([o.mass for o in scenario.objects])
        self.effective_mass = model.effective_masses()
        self.lower, self.upper = scenario.center_bounds()
        self.command_bounds = (model.actuators.lower, model.actuators.upper)
        if initial_state is None:
            initial_state = interleave(
                scenario.starts(), np.array([o.start_velocity for o in scenario.objects])
            )
        self.state = np.array(initial_state, dtype=float)
        self.time = 0.0
        self.substeps = max(1, math.ceil(self.sample_time / self.settings.fine_step - 1e-9))
        self.contacts: list[Contact] = []
        self.wall_hits = 0
        self._touching = np.zeros((m, m), dtype=bool)
        self.min_clearance = math.inf
        self._check_contacts(count=False)
        self._frames: deque[np.ndarray] = deque(
            [self._camera()] * (self.settings.delay + 1), maxlen=self.settings.delay + 1
        )

    # ------------------------------------------------------------------ protocol

    def measure(self) -> np.ndarray:
        """The camera frame taken ``delay`` samples ago (noise included), ``(M, D)``."""
        return self._frames[0].copy()

    def apply(self, commands: np.ndarray) -> None:
        """Hold ``commands (A,)`` for one sample time, integrating at the fine step."""
        v = np.clip(np.asarray(commands, dtype=float), *self.command_bounds)
        dt = self.sample_time / self.substeps
        for _ in range(self.substeps):
            self._fine_step(v, dt)
        self._frames.append(self._camera())

    # ------------------------------------------------------------------ physics

    def positions(self) -> np.ndarray:
        """True positions ``(M, D)`` now."""
        return self.state[:, 0::2].copy()

    def _camera(self) -> np.ndarray:
        p = self.state[:, 0::2].copy()
        if self.settings.noise > 0:
            p += self.settings.noise * self.rng.standard_normal(p.shape)
        return p

    def _acceleration(self, p: np.ndarray, vel: np.ndarray, v: np.ndarray) -> np.ndarray:
        force = np.einsum("mad,a->md", self.field.all_gains(p), v)
        d = self.settings.mismatch.damping
        if d:
            force = force - d * vel
        return force / self.effective_mass[:, None]

    def _fine_step(self, v: np.ndarray, dt: float) -> None:
        s = self.state
        p, vel = s[:, 0::2], s[:, 1::2]
        # RK4 on (p, vel) with the command held
        k1p, k1v = vel, self._acceleration(p, vel, v)
        k2p = vel + 0.5 * dt * k1v
        k2v = self._acceleration(p + 0.5 * dt * k1p, k2p, v)
        k3p = vel + 0.5 * dt * k2v
        k3v = self._acceleration(p + 0.5 * dt * k2p, k3p, v)
        k4p = vel + dt * k3v
        k4v = self._acceleration(p + dt * k3p, k4p, v)
        p = p + dt / 6.0 * (k1p + 2 * k2p + 2 * k3p + k4p)
        vel = vel + dt / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
        rolling = self.settings.mismatch.rolling
        if rolling:
            loss = rolling * self.settings.gravity * self.mass / self.effective_mass * dt
            speed = np.linalg.norm(vel, axis=1)
            keep = np.where(speed > loss, 1.0 - loss / np.maximum(speed, 1e-300), 0.0)
            vel = vel * keep[:, None]
        # walls: centres one radius inside, the velocity into a wall is stopped
        below = p < self.lower
        above = p > self.upper
        hit = (below & (vel < 0)) | (above & (vel > 0))
        if np.any(below | above):
            self.wall_hits += int(np.count_nonzero(hit))
            p = np.clip(p, self.lower, self.upper)
            vel = np.where(hit, 0.0, vel)
        s[:, 0::2], s[:, 1::2] = p, vel
        self.time += dt
        self._check_contacts(count=True)

    def _check_contacts(self, count: bool) -> None:
        m = len(self.radii)
        if m < 2:
            return
        p = self.state[:, 0::2]
        diff = p[:, None, :] - p[None, :, :]
        dist = np.sqrt(np.sum(diff * diff, axis=2))
        reach = self.radii[:, None] + self.radii[None, :]
        gap = dist - reach
        iu = np.tril_indices(m, -1)
        self.min_clearance = min(self.min_clearance, float(gap[iu].min()))
        touching = gap <= 0
        np.fill_diagonal(touching, False)
        if not touching.any():
            self._touching[:] = False
            return
        for k, i in zip(*np.nonzero(np.tril(touching, -1)), strict=True):
            speed = self._collide(int(k), int(i), dist[k, i])
            if count and not self._touching[k, i]:
                self.contacts.append(Contact(time=self.time, pair=(int(k), int(i)), speed=speed))
        self._touching = touching | touching.T

    def _collide(self, k: int, i: int, dist: float) -> float:
        """Resolve an overlap of balls ``k`` and ``i``; return the approach speed."""
        s = self.state
        pk, pi = s[k, 0::2], s[i, 0::2]
        if dist > 0:
            n = (pk - pi) / dist
        else:  # coincident centres: separate along x
            n = np.eye(self.dim)[0]
        mk, mi = self.mass[k], self.mass[i]
        rel = float((s[k, 1::2] - s[i, 1::2]) @ n)
        speed = max(-rel, 0.0)
        if rel < 0:  # approaching: exchange momentum along n
            j = -(1.0 + self.settings.restitution) * rel / (1.0 / mk + 1.0 / mi)
            s[k, 1::2] += j / mk * n
            s[i, 1::2] -= j / mi * n
        overlap = self.radii[k] + self.radii[i] - dist
        if overlap > 0:  # push apart, inversely to the masses, staying inside the walls
            s[k, 0::2] = np.clip(pk + overlap * mi / (mk + mi) * n, self.lower[k], self.upper[k])
            s[i, 0::2] = np.clip(pi - overlap * mk / (mk + mi) * n, self.lower[i], self.upper[i])
        return speed
