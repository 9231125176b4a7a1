"""The platform the tracker drives: a small :class:`Platform` protocol and a simulator of it.

:class:`SimulatedPlatform` integrates the objects with RK4 at a fine step (1 ms by default)
under the force ``field.force`` of the actuator commands, held constant over each control
period ``Ts`` (the force is re-evaluated along the path: the *command*, not the force, is
what an actuator driver holds). Any field of the :class:`~fieldplan.model.ForceField`
protocol and any built-in body (point mass ``m_e x'' = F``, drag mass ``m x'' = F - gamma x'``,
overdamped ``gamma x' = F`` with its velocity entries kept at zero) in 2D or 3D. The plant's
field may differ from the planner's model (``c``, ``b``, ``c_spread`` of the monopole;
``gain``, ``gain_spread`` of any field), and it adds what the model leaves out, each a setting
of :class:`~fieldplan.tracking.settings.PlantSettings`:

- viscous damping ``-d v`` and rolling resistance ``C_rr m g`` against the motion (the latter
  applied after each fine step as a loss of speed that stops at zero: a ball at rest stays at
  rest until the field beats it). Both act on bodies with mass; on an overdamped body they act
  on its zero velocity entries, that is not at all (see
  :class:`~fieldplan.tracking.settings.Mismatch`);
- camera noise (Gaussian, per axis) and a measurement delay of whole samples;
- ball-ball contact: detected at every fine step when two balls overlap, counted once per
  touch, and resolved as a collision along the line of centres with the coefficient of
  restitution (momentum is conserved, the overlap removed);
  An overdamped body has no momentum: a contact with one only removes the overlap (split
  equally) and stops the approaching normal velocity of a massive partner;
- workspace walls: a ball's centre stays one radius inside; the velocity into a wall is set to
  zero (the ball stops there);
- static obstacles (``scenario.obstacles``): an object that reaches one is put back on its
  surface (centre one radius away, along the gradient of ``Obstacle.distance``) and its
  velocity into the obstacle is set to zero: it stops there like at a wall (no reflection).
  Each touch is counted once, as an :class:`ObstacleContact`;
- disturbances (``PlantSettings.disturbances``, :mod:`fieldplan.tracking.disturbances`): a
  kick adds to a velocity at the fine step of its time, a stick holds an object still over an
  interval, a drift adds a constant force.

Every random draw comes from ``numpy.random.default_rng(seed)``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ..model import Model, MonopoleField
from ..notation import interleave
from ..scenario import Scenario
from .settings import PlantSettings

#: Body kinds the simulator (and the tracker) know.
BODY_KINDS = ("point", "drag", "overdamped")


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


@dataclass(frozen=True)
class ObstacleContact:
    """An object touching a static obstacle (counted once per touch).

    Attributes
    ----------
    time
        s.
    object
        Index of the object.
    obstacle
        Index in ``scenario.obstacles``.
    speed
        Speed into the obstacle along its normal, m/s.
    """

    time: float
    object: int
    obstacle: int
    speed: float


@dataclass(frozen=True)
class ScaledField:
    """A field whose force on object ``j`` is ``factor[j]`` times that of ``base``: the
    plant's field under a relative force-gain error (any field of the protocol)."""

    base: Any
    factor: np.ndarray

    @property
    def name(self) -> str:
        return str(self.base.name)

    @property
    def dim(self) -> int:
        return int(self.base.dim)

    @property
    def actuators(self) -> Any:
        return self.base.actuators

    @property
    def linear_in_command(self) -> bool:
        return bool(self.base.linear_in_command)

    @property
    def description(self) -> str:
        return f"{self.base.description} (force scaled per object)"

    def force_scale(self, j: int) -> float:
        return float(self.factor[j]) * float(self.base.force_scale(j))

    def force(self, j: int, position: np.ndarray, command: np.ndarray) -> np.ndarray:
        return float(self.factor[j]) * np.asarray(self.base.force(j, position, command))

    def force_sym(self, j: int, position: Any, command: Any) -> Any:
        return float(self.factor[j]) * self.base.force_sym(j, position, command)

    def gains(self, j: int, position: np.ndarray) -> np.ndarray:
        return float(self.factor[j]) * np.asarray(self.base.gains(j, position))


class MonopoleForces:
    """``(M, D)`` forces of a :class:`~fieldplan.model.MonopoleField` on every object, for a
    plant that evaluates them thousands of times a second: eq. (19) summed per axis over the
    coils without forming the ``(M, A, D)`` gains (the same sum as ``field_forces``, in
    another order of the additions: the results agree to rounding, ~1e-16 relative)."""

    def __init__(self, field: MonopoleField) -> None:
        self._coils = np.ascontiguousarray(np.asarray(field.actuators.positions, float).T)
        m = max(np.size(field.c), np.size(field.b))
        self._c = np.broadcast_to(np.asarray(field.c, float), (m,))[:, None].copy()
        self._b2 = (np.broadcast_to(np.asarray(field.b, float), (m,)) ** 2)[:, None].copy()

    def __call__(self, positions: np.ndarray, command: np.ndarray) -> np.ndarray:
        d = self._coils[:, None, :] - positions.T[:, :, None]  # (D, M, A)
        r2 = np.einsum("dma,dma->ma", d, d)
        r2 += self._b2
        w = (self._c * command[None, :]) / (r2 * r2 * r2)
        return np.einsum("dma,ma->md", d, w)


def field_forces(field: Any, positions: np.ndarray, command: np.ndarray) -> np.ndarray:
    """``(M, D)`` forces of ``field`` on every object at ``positions (M, D)``, N.

    Uses the field's vectorized ``all_gains`` when it has one (the monopole), else
    ``field.force`` object by object.
    """
    if hasattr(field, "all_gains"):
        return np.einsum("mad,a->md", field.all_gains(positions), command)
    p = np.asarray(positions, dtype=float)
    return np.stack([np.asarray(field.force(j, p[j], command), float) for j in range(len(p))])


class SimulatedPlatform:
    """Objects on a simulated actuator array (see the module docstring).

    Parameters
    ----------
    scenario
        The scenario the plan solves: platform, field, objects and obstacles.
    sample_time
        ``Ts``, s.
    settings
        Plant settings (mismatch, noise, delay, fine step, restitution).
    seed
        Seed of every random draw (per-object ``c`` / gain spread, camera noise).
    initial_state
        ``(M, 2D)`` true initial state; default: the scenario's starts at their start velocities.
    model
        The planner's model (default: built from the scenario); the plant starts from it.

    Attributes
    ----------
    state
        ``(M, 2D)`` true state now (an overdamped body's velocity entries stay zero).
    time
        s since the start.
    contacts
        Every :class:`Contact` so far.
    obstacle_contacts
        Every :class:`ObstacleContact` so far.
    wall_hits
        Number of times a ball was stopped by a wall.
    min_clearance
        Smallest surface-to-surface distance of two balls seen at any fine step, m.
    min_obstacle_clearance
        Smallest surface-to-surface distance of an object and an obstacle, m.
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
        from .disturbances import DisturbanceState, parse_disturbances

        self.settings = settings or PlantSettings()
        self.sample_time = float(sample_time)
        self.rng = np.random.default_rng(seed)
        model = model or build_model(scenario)
        mm = self.settings.mismatch
        field = model.field
        m = len(scenario.objects)
        if isinstance(field, MonopoleField):
            spread = 1.0 + mm.c_spread * self.rng.standard_normal(m) if mm.c_spread > 0 else 1.0
            c = np.asarray(field.c) * (1.0 + mm.c) * np.maximum(spread, 0.1)
            if mm.gain or mm.gain_spread:
                c = c * self._gain_factors(m)
            self.field: Any = MonopoleField(
                actuators=field.actuators, c=c, b=np.asarray(field.b) * (1.0 + mm.b)
            )
        else:
            if mm.monopole_only:
                raise ValueError(
                    f"mismatch c, b and c_spread are constants of the monopole field, not of "
                    f"{field.name!r}: use gain and gain_spread"
                )
            self.field = (
                ScaledField(field, self._gain_factors(m)) if (mm.gain or mm.gain_spread) else field
            )
        self.dim = scenario.dim
        #: the disturbances of ``settings.disturbances`` (kicks, sticks, drifts)
        self.disturbances = DisturbanceState(
            parse_disturbances(self.settings.disturbances), m, self.dim
        )
        self.radii = scenario.radii()
        self.mass = np.array([o.mass for o in scenario.objects])
        self.effective_mass = model.effective_masses()
        kinds = [getattr(b, "kind", "") for b in model.bodies]
        for j, kind in enumerate(kinds):
            if kind not in BODY_KINDS:
                raise ValueError(
                    f"object {j}: the simulated platform has no body {kind!r} "
                    f"(known: {', '.join(BODY_KINDS)})"
                )
        self.kinds = tuple(kinds)
        self._overdamped = np.array([k == "overdamped" for k in kinds])
        self._any_overdamped = bool(self._overdamped.any())
        gamma = np.array([float(getattr(b, "drag", 0.0)) for b in model.bodies])
        # the drag a body's velocity meets: its own (drag bodies) plus the damping mismatch
        self._drag = np.where(self._overdamped, 0.0, gamma * (1.0 + mm.drag) + mm.damping)
        self._gamma = np.where(self._overdamped, gamma, 1.0)
        self._mass_div = np.where(self._overdamped, 1.0, self.effective_mass)
        self._has_drag = bool(np.any(self._drag))
        #: the plant's forces ``(M, D)`` at positions ``(M, D)`` under a command ``(A,)``
        self._forces: Any = (
            MonopoleForces(self.field)
            if isinstance(self.field, MonopoleField)
            else (lambda p, v: field_forces(self.field, p, v))
        )
        self.lower, self.upper = scenario.center_bounds()
        self.obstacles = tuple(scenario.obstacles)
        self.command_bounds = (model.actuators.lower, model.actuators.upper)
        if initial_state is None:
            initial_state = interleave(
                scenario.starts(), np.array([o.start_velocity for o in scenario.objects])
            )
        self.state = np.array(initial_state, dtype=float)
        if self._any_overdamped:
            self.state[self._overdamped, 1::2] = 0.0
        self.time = 0.0
        self.substeps = max(1, math.ceil(self.sample_time / self.settings.fine_step - 1e-9))
        self.contacts: list[Contact] = []
        self.obstacle_contacts: list[ObstacleContact] = []
        self.wall_hits = 0
        self._touching = np.zeros((m, m), dtype=bool)
        self._pairs = np.tril_indices(m, -1)  # (k, i), k > i, in the row-major order
        self._reach = (self.radii[:, None] + self.radii[None, :])[self._pairs]
        self._on_obstacle = np.zeros((m, len(self.obstacles)), dtype=bool)
        self._od_velocity = np.zeros((m, self.dim))
        self.min_clearance = math.inf
        self.min_obstacle_clearance = math.inf
        self._check_contacts(count=False)
        self._check_obstacles(count=False)
        self._frames: deque[np.ndarray] = deque(
            [self._camera()] * (self.settings.delay + 1), maxlen=self.settings.delay + 1
        )

    def _gain_factors(self, m: int) -> np.ndarray:
        mm = self.settings.mismatch
        spread = (
            1.0 + mm.gain_spread * self.rng.standard_normal(m) if mm.gain_spread > 0 else np.ones(m)
        )
        return (1.0 + mm.gain) * np.maximum(spread, 0.1)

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

    def velocities(self) -> np.ndarray:
        """True velocities ``(M, D)`` now (an overdamped body's over the last fine step)."""
        vel = self.state[:, 1::2].copy()
        if self._any_overdamped:
            vel[self._overdamped] = self._od_velocity[self._overdamped]
        return vel

    def forces(self, command: np.ndarray) -> np.ndarray:
        """``(M, D)`` forces of the plant's field at the true positions now, N."""
        return field_forces(self.field, self.state[:, 0::2], np.asarray(command, float))

    def _camera(self) -> np.ndarray:
        p = self.state[:, 0::2].copy()
        if self.settings.noise > 0:
            p += self.settings.noise * self.rng.standard_normal(p.shape)
        return p

    def _derivative(
        self, p: np.ndarray, vel: np.ndarray, v: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(p', vel')`` of every body under the held command ``v``."""
        force = self._forces(p, v)
        if self.disturbances.has_drift:
            force = force + self.disturbances.drift
        if self._has_drag:
            force = force - self._drag[:, None] * vel
        acc = force / self._mass_div[:, None]
        if not self._any_overdamped:
            return vel, acc
        od = self._overdamped[:, None]
        return np.where(od, force / self._gamma[:, None], vel), np.where(od, 0.0, acc)

    def _fine_step(self, v: np.ndarray, dt: float) -> None:
        s = self.state
        if self.disturbances.items:
            self.disturbances.before_step(s, self.time)
        p0, vel = s[:, 0::2], s[:, 1::2]
        # RK4 on (p, vel) with the command held
        k1p, k1v = self._derivative(p0, vel, v)
        k2p, k2v = self._derivative(p0 + 0.5 * dt * k1p, vel + 0.5 * dt * k1v, v)
        k3p, k3v = self._derivative(p0 + 0.5 * dt * k2p, vel + 0.5 * dt * k2v, v)
        k4p, k4v = self._derivative(p0 + dt * k3p, vel + dt * k3v, v)
        p = p0 + dt / 6.0 * (k1p + 2 * k2p + 2 * k3p + k4p)
        vel = vel + dt / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
        rolling = self.settings.mismatch.rolling
        if rolling:
            loss = rolling * self.settings.gravity * self.mass / self._mass_div * dt
            speed = np.linalg.norm(vel, axis=1)
            keep = np.where(speed > loss, 1.0 - loss / np.maximum(speed, 1e-300), 0.0)
            vel = vel * keep[:, None]
        if self.disturbances.items:
            s[:, 0::2], s[:, 1::2] = p, vel
            self.disturbances.after_step(s, self.time + dt)
            p, vel = s[:, 0::2].copy(), s[:, 1::2].copy()
        moving = vel
        if self._any_overdamped:
            self._od_velocity = np.where(self._overdamped[:, None], (p - p0) / dt, 0.0)
            moving = np.where(self._overdamped[:, None], self._od_velocity, vel)
        # walls: centres one radius inside, the velocity into a wall is stopped
        below = p < self.lower
        above = p > self.upper
        hit = (below & (moving < 0)) | (above & (moving > 0))
        if np.any(below | above):
            self.wall_hits += int(np.count_nonzero(hit))
            p = np.clip(p, self.lower, self.upper)
            vel = np.where(hit, 0.0, vel)
        s[:, 0::2], s[:, 1::2] = p, vel
        self.time += dt
        if self.obstacles:
            self._check_obstacles(count=True)
        self._check_contacts(count=True)

    def _check_obstacles(self, count: bool) -> None:
        if not self.obstacles:
            return
        s = self.state
        for i, ob in enumerate(self.obstacles):
            gap = np.asarray(ob.distance(s[:, 0::2]), dtype=float) - self.radii
            self.min_obstacle_clearance = min(self.min_obstacle_clearance, float(gap.min()))
            inside = gap < 0
            for j in (int(i_) for i_ in np.nonzero(inside)[0]):
                n = _normal(ob, s[j, 0::2])
                s[j, 0::2] = np.clip(s[j, 0::2] - gap[j] * n, self.lower[j], self.upper[j])
                vel = self.velocities()[j]
                vn = float(vel @ n)
                if vn < 0 and not self._overdamped[j]:
                    s[j, 1::2] -= vn * n  # stopped at the surface, like at a wall
                if count and not self._on_obstacle[j, i]:
                    self.obstacle_contacts.append(
                        ObstacleContact(time=self.time, object=j, obstacle=i, speed=max(-vn, 0.0))
                    )
            self._on_obstacle[:, i] = gap <= 1e-12

    def _check_contacts(self, count: bool) -> None:
        m = len(self.radii)
        if m < 2:
            return
        p = self.state[:, 0::2]
        rows, cols = self._pairs
        diff = p[rows] - p[cols]
        dist = np.sqrt(np.einsum("nd,nd->n", diff, diff))
        gap = dist - self._reach
        self.min_clearance = min(self.min_clearance, float(gap.min()))
        hit = gap <= 0
        if not hit.any():
            if self._touching.any():
                self._touching[:] = False
            return
        touching = np.zeros((m, m), dtype=bool)
        for n in np.flatnonzero(hit):
            k, i = int(rows[n]), int(cols[n])
            touching[k, i] = True
            speed = self._collide(k, i, float(dist[n]))
            if count and not self._touching[k, i]:
                self.contacts.append(Contact(time=self.time, pair=(k, i), speed=speed))
        self._touching = touching | touching.T

    def _collide(self, k: int, i: int, dist: float) -> float:
        """Resolve an overlap of balls ``k`` and ``i``; return the approach speed."""
        s = self.state
        pk, pi = s[k, 0::2], s[i, 0::2]
        if dist > 0:
            n = (pk - pi) / dist
        else:  # coincident centres: separate along x
            n = np.eye(self.dim)[0]
        if self._overdamped[k] or self._overdamped[i]:
            return self._collide_overdamped(k, i, n, dist)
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

    def _collide_overdamped(self, k: int, i: int, n: np.ndarray, dist: float) -> float:
        """A contact with an overdamped body: no momentum to exchange; the overlap is split
        equally and a massive partner's velocity towards the other is stopped."""
        s = self.state
        vel = self.velocities()
        rel = float((vel[k] - vel[i]) @ n)
        for obj, sign in ((k, 1.0), (i, -1.0)):
            if not self._overdamped[obj]:
                vn = float(s[obj, 1::2] @ n) * sign
                if vn < 0:
                    s[obj, 1::2] -= sign * vn * n
        overlap = self.radii[k] + self.radii[i] - dist
        if overlap > 0:
            s[k, 0::2] = np.clip(s[k, 0::2] + 0.5 * overlap * n, self.lower[k], self.upper[k])
            s[i, 0::2] = np.clip(s[i, 0::2] - 0.5 * overlap * n, self.lower[i], self.upper[i])
        return max(-rel, 0.0)


def _normal(obstacle: Any, point: np.ndarray, eps: float = 1e-7) -> np.ndarray:
    """Outward unit normal of an obstacle at ``point``: the central-difference gradient of
    its ``distance`` (works for any obstacle with a distance function)."""
    d = len(point)
    grad = np.empty(d)
    for a in range(d):
        e = np.zeros(d)
        e[a] = eps
        grad[a] = (float(obstacle.distance(point + e)) - float(obstacle.distance(point - e))) / (
            2 * eps
        )
    norm = float(np.linalg.norm(grad))
    return grad / norm if norm > 0 else np.eye(d)[0]
