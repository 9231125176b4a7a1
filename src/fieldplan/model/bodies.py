"""Body dynamics (paper eqs. 15-16) and their time discretization (eqs. 11-12).

A body is a small protocol, :class:`Body`: ``derivative(state, force)`` of the interleaved
state ``(x, vx, y, vy[, z, vz])`` under a force ``(D,)``. Three are built in:

- :class:`PointMass`: ``m_e x'' = F`` (a rolling ball, ``m_e = 7/5 m``; paper eq. 16);
- :class:`DragMass`: ``m x'' = F - gamma x'`` (a particle with viscous drag, as in
  microfluidics);
- :class:`Overdamped`: ``gamma x' = F`` (a massless, overdamped particle). It has no
  velocity state: its velocity entries stay at zero.

Everything works on NumPy arrays and on CasADi symbols alike: the functions only use
indexing, arithmetic and :func:`_stack`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import casadi as ca
import numpy as np


def _stack(parts: list[Any]) -> Any:
    if any(isinstance(p, ca.SX | ca.MX | ca.DM) for p in parts):
        return ca.vertcat(*parts)
    return np.array([np.asarray(p, dtype=float).reshape(()) for p in parts])


@runtime_checkable
class Body(Protocol):
    """Dynamics of one object.

    Attributes
    ----------
    dim
        Workspace dimension ``D``.
    kind
        ``"point"``, ``"drag"``, ``"overdamped"`` or a plugin's name.
    """

    @property
    def dim(self) -> int: ...

    @property
    def kind(self) -> str: ...

    def derivative(self, state: Any, force: Any) -> Any:
        """State derivative ``(2D,)`` of a state ``(2D,)`` under a force ``(D,)``."""
        ...


@dataclass(frozen=True)
class PointMass:
    """A frictionless point mass, ``x' = A x + B u`` with ``B = [0, 1/m_e]`` per axis.

    Attributes
    ----------
    effective_mass
        ``m_e``, kg: ``7/5 m`` for a rolling ball (paper eq. 16).
    dim
        Workspace dimension ``D``; the state is ``(x, vx, y, vy[, z, vz])``.
    """

    effective_mass: float
    dim: int = 2
    kind: str = "point"

    def derivative(self, state: Any, force: Any) -> Any:
        """State derivative ``(2D,)`` of a state ``(2D,)`` under a force ``(D,)``."""
        parts = []
        for a in range(self.dim):
            parts.append(state[2 * a + 1])
            parts.append(force[a] / self.effective_mass)
        return _stack(parts)


@dataclass(frozen=True)
class DragMass:
    """A mass with linear viscous drag, ``m x'' = F - gamma x'``.

    Attributes
    ----------
    effective_mass
        ``m``, kg.
    drag
        ``gamma``, N s/m. With RK4 and ``h`` the step, ``h gamma / m`` must stay below
        about 2.8 for the integration to be stable (use :class:`Overdamped` otherwise).
    dim
        Workspace dimension ``D``.
    """

    effective_mass: float
    drag: float
    dim: int = 2
    kind: str = "drag"

    def derivative(self, state: Any, force: Any) -> Any:
        """State derivative ``(2D,)``."""
        parts = []
        for a in range(self.dim):
            parts.append(state[2 * a + 1])
            parts.append((force[a] - self.drag * state[2 * a + 1]) / self.effective_mass)
        return _stack(parts)


@dataclass(frozen=True)
class Overdamped:
    """A massless overdamped particle, ``gamma x' = F`` (low Reynolds number).

    The state keeps the interleaved layout of :mod:`fieldplan.notation`; the velocity
    entries have zero derivative and stay at their initial value, which must be zero.
    The particle's velocity at any time is ``F / gamma``.

    Attributes
    ----------
    drag
        ``gamma``, N s/m (Stokes: ``6 pi mu r``).
    dim
        Workspace dimension ``D``.
    """

    drag: float
    dim: int = 2
    kind: str = "overdamped"

    def derivative(self, state: Any, force: Any) -> Any:
        """State derivative ``(2D,)``: ``x' = F / gamma``, velocity entries constant."""
        parts = []
        for a in range(self.dim):
            parts.append(force[a] / self.drag)
            parts.append(0.0 * state[2 * a + 1])
        return _stack(parts)


def discrete_step(
    derivative: Callable[[Any], Any], state: Any, h: Any, integrator: str = "rk4"
) -> Any:
    """One step of length ``h`` of ``x' = derivative(x)``: RK4 (eq. 12) or forward Euler.

    Parameters
    ----------
    derivative
        The right-hand side as a function of the state only (the force or command that
        is held over the step is bound in it by the caller).
    state
        State at the start of the step.
    h
        Step length, s (a number or a symbol with a free final time).
    integrator
        ``"rk4"`` or ``"euler"``.
    """
    if integrator == "euler":
        return state + h * derivative(state)
    if integrator != "rk4":
        raise ValueError(f"unknown integrator {integrator!r}")
    k1 = derivative(state)
    k2 = derivative(state + h / 2 * k1)
    k3 = derivative(state + h / 2 * k2)
    k4 = derivative(state + h * k3)
    return state + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
