"""Body dynamics (paper eqs. 15-16) and their time discretization (eqs. 11-12).

Works on NumPy arrays and on CasADi symbols alike: the functions only use indexing,
arithmetic and :func:`_stack`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np


def _stack(parts: list[Any]) -> Any:
    if any(isinstance(p, ca.SX | ca.MX | ca.DM) for p in parts):
        return ca.vertcat(*parts)
    return np.array([np.asarray(p, dtype=float).reshape(()) for p in parts])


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

    def derivative(self, state: Any, force: Any) -> Any:
        """State derivative ``(2D,)`` of a state ``(2D,)`` under a force ``(D,)``."""
        parts = []
        for a in range(self.dim):
            parts.append(state[2 * a + 1])
            parts.append(force[a] / self.effective_mass)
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
