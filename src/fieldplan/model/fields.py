"""Force fields ``u_j = F_j(x_j, v)`` (paper eq. 3) and the Magman monopole model (eqs. 18-21).

A force field is a small protocol with a numeric (NumPy) and a symbolic (CasADi)
evaluation of the same formula; the contract test checks that they agree and that the
symbolic derivatives match finite differences.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import casadi as ca
import numpy as np

from ..scenario import Scenario
from .actuators import ActuatorArray
from .bodies import PointMass


@runtime_checkable
class ForceField(Protocol):
    """The force an actuator array exerts on each object.

    Attributes
    ----------
    name
        Short name of the model.
    dim
        Workspace dimension ``D``.
    actuators
        The actuator array; ``A = actuators.count``.
    linear_in_command
        True when ``F_j(x, v) = G_j(x)^T v`` (then :meth:`gains` is defined).
    """

    name: str
    dim: int
    actuators: ActuatorArray
    linear_in_command: bool

    def force(self, j: int, position: np.ndarray, command: np.ndarray) -> np.ndarray:
        """Force ``(D,)`` on object ``j`` at ``position (D,)`` under ``command (A,)``, N."""
        ...

    def force_sym(self, j: int, position: Any, command: Any) -> Any:
        """The same as :meth:`force` on CasADi symbols; returns a ``(D, 1)`` expression."""
        ...

    def gains(self, j: int, position: np.ndarray) -> np.ndarray:
        """``G_j(x)`` of paper eq. (21) as ``(A, D)``: force = ``G.T @ v``."""
        ...


@dataclass(frozen=True)
class MonopoleField:
    """Coils as magnetic monopoles, the Magman model (paper eqs. 18-21).

    ``G_{a,k}(p) = c (X_k,a - p_a) / (|p - X_k|^2 + b^2)^3``: attractive (towards the coil),
    exponent 3 (an empirical fit), linear in the command ``v``. The peak force of one
    coil is at the distance ``b / sqrt(5)`` from its axis.

    Attributes
    ----------
    actuators
        Coil positions and command bounds.
    c
        ``(M,)`` strength per object, N m^5 per unit command.
    b
        ``(M,)`` length constant per object, m.
    """

    actuators: ActuatorArray
    c: np.ndarray
    b: np.ndarray
    name: str = "monopole"
    linear_in_command: bool = True

    @property
    def dim(self) -> int:
        """Workspace dimension ``D``."""
        return int(self.actuators.positions.shape[1])

    def gains(self, j: int, position: np.ndarray) -> np.ndarray:
        """``(A, D)`` gain matrix ``G_j(x)``, eq. (21)."""
        diff = self.actuators.positions - np.asarray(position, dtype=float)[None, :]
        r2 = np.sum(diff * diff, axis=1) + self.b[j] ** 2
        return diff * (self.c[j] / r2**3)[:, None]

    def all_gains(self, positions: np.ndarray) -> np.ndarray:
        """``(M, A, D)`` gain matrices of all objects at ``positions (M, D)``."""
        diff = self.actuators.positions[None, :, :] - np.asarray(positions, float)[:, None, :]
        r2 = np.sum(diff * diff, axis=2) + self.b[:, None] ** 2
        return diff * (self.c[:, None] / r2**3)[:, :, None]

    def force(self, j: int, position: np.ndarray, command: np.ndarray) -> np.ndarray:
        """Force ``(D,)`` on object ``j``, N (eq. 20)."""
        return self.gains(j, position).T @ np.asarray(command, dtype=float)

    def gains_sym(self, j: int, position: Any) -> Any:
        """Symbolic ``(A, D)`` gain matrix for a ``(D, 1)`` CasADi position."""
        pos = ca.DM(self.actuators.positions)
        a = self.actuators.count
        diff = pos - ca.repmat(ca.reshape(position, 1, self.dim), a, 1)
        r2 = ca.sum2(diff * diff) + float(self.b[j]) ** 2
        w = float(self.c[j]) / r2**3
        return diff * ca.repmat(w, 1, self.dim)

    def force_sym(self, j: int, position: Any, command: Any) -> Any:
        """Symbolic force ``(D, 1)``."""
        return ca.mtimes(self.gains_sym(j, position).T, command)


@dataclass(frozen=True)
class Model:
    """Everything the planner and the tracker need to know about the platform.

    Attributes
    ----------
    actuators
        The actuator array (``A`` actuators).
    field
        The force field.
    bodies
        ``(M,)`` body dynamics, one per object.
    """

    actuators: ActuatorArray
    field: ForceField
    bodies: tuple[PointMass, ...]

    @property
    def dim(self) -> int:
        """Workspace dimension ``D``."""
        return self.field.dim

    def effective_masses(self) -> np.ndarray:
        """``(M,)`` effective masses, kg."""
        return np.array([b.effective_mass for b in self.bodies])


def build_model(scenario: Scenario) -> Model:
    """The platform model a scenario describes."""
    p = scenario.platform
    actuators = ActuatorArray.grid(
        p.grid[0], p.grid[1], p.pitch, origin=p.origin, bounds=p.command_bounds
    )
    if scenario.field.model != "monopole":  # the scenario reader already refuses others
        raise ValueError(f"unknown field model {scenario.field.model!r}")
    field = MonopoleField(
        actuators=actuators,
        c=np.array([o.c for o in scenario.objects]),
        b=np.array([o.b for o in scenario.objects]),
    )
    bodies = tuple(PointMass(o.effective_mass, dim=scenario.dim) for o in scenario.objects)
    return Model(actuators=actuators, field=field, bodies=bodies)
