"""Force fields ``u_j = F_j(x_j, v)`` (paper eq. 3) and the Magman monopole model (eqs. 18-21).

A force field is a small protocol with a numeric (NumPy) and a symbolic (CasADi)
evaluation of the same formula; the contract test checks that they agree and that the
symbolic derivatives match finite differences.
"""

from __future__ import annotations

import importlib
import sys
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import casadi as ca
import numpy as np

from .actuators import ActuatorArray
from .bodies import Body, DragMass, Overdamped, PointMass

if TYPE_CHECKING:  # the model is built from a scenario; it never imports one
    from ..scenario import Scenario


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

    @property
    def description(self) -> str:
        """One line: the physics and its main assumption."""
        ...

    def force_scale(self, j: int) -> float:
        """A typical force on object ``j``, N: the largest force one actuator at full
        command exerts (scales the NLP and the checker's force tolerance)."""
        ...

    def force(self, j: int, position: np.ndarray, command: np.ndarray) -> np.ndarray:
        """Force ``(D,)`` on object ``j`` at ``position (D,)`` under ``command (A,)``, N."""
        ...

    def force_sym(self, j: int, position: Any, command: Any) -> Any:
        """The same as :meth:`force` on CasADi symbols; returns a ``(D, 1)`` expression."""
        ...

    def gains(self, j: int, position: np.ndarray) -> np.ndarray:
        """``G_j(x)`` of paper eq. (21) as ``(A, D)``: force = ``G.T @ v`` (linear fields;
        a field that is not linear in the command raises ``NotImplementedError``)."""
        ...

    @classmethod
    def from_scenario(cls, scenario: Scenario, actuators: ActuatorArray) -> ForceField:
        """Build the field for a scenario: ``scenario.field.params`` holds the ``[field]``
        keys other than ``model``, ``scenario.objects[j].field`` the per-object ones.
        Raise ``ValueError`` with a plain-words message for a bad parameter."""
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
    def description(self) -> str:
        """One line on the physics."""
        return ("coils as magnetic monopoles (Magman, paper eq. 19): attractive, "
                "F = sum_k c (X_k - p) / (|p - X_k|^2 + b^2)^3 v_k, linear in v")

    def force_scale(self, j: int) -> float:
        """Peak force of one coil at full command, at the distance ``b / sqrt(5)``, N."""
        d = float(self.b[j]) / np.sqrt(5.0)
        vmax = max(abs(self.actuators.lower), abs(self.actuators.upper))
        return float(self.c[j]) * d / (d * d + float(self.b[j]) ** 2) ** 3 * vmax

    @classmethod
    def from_scenario(cls, scenario: Scenario, actuators: ActuatorArray) -> MonopoleField:
        """The monopole field with each object's ``c`` and ``b``."""
        return cls(
            actuators=actuators,
            c=np.array([o.c for o in scenario.objects]),
            b=np.array([o.b for o in scenario.objects]),
        )

    @property
    def dim(self) -> int:
        """Workspace dimension ``D``."""
        return int(self.actuators.positions.shape[1])

    def gains(self, j: int, position: np.ndarray) -> np.ndarray:
        """``(A, D)`` gain matrix ``G_j(x)``, eq. (21)."""
        diff = self.actuators.positions - np.asarray(position, dtype=float)[None, :]
        r2 = np.sum(diff * diff, axis=1) + self.b[j] ** 2
        return diff * (self.c[j] / r2**3)[:, None]

    def gains_at(self, j: int, positions: np.ndarray) -> np.ndarray:
        """``(P, A, D)`` gain matrices of object ``j`` at ``positions (P, D)``: :meth:`gains`
        at many points in one call (an optional method; the pre-check uses it when a field
        has it)."""
        diff = self.actuators.positions[None, :, :] - np.asarray(positions, float)[:, None, :]
        r2 = np.sum(diff * diff, axis=2) + self.b[j] ** 2
        return diff * (self.c[j] / r2**3)[:, :, None]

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
    bodies: tuple[Body, ...]

    @property
    def dim(self) -> int:
        """Workspace dimension ``D``."""
        return self.field.dim

    def effective_masses(self) -> np.ndarray:
        """``(M,)`` effective masses, kg (NaN for a massless, overdamped body)."""
        return np.array([getattr(b, "effective_mass", np.nan) for b in self.bodies])


#: Built-in field models by name; ``"package.module:ClassName"`` loads a plugin.
BUILTIN_FIELDS = {
    "monopole": "fieldplan.model.fields:MonopoleField",
    "dielectrophoresis": "fieldplan.model.dep:DielectrophoresisField",
}


def stacked_gains(field: Any, positions: np.ndarray) -> np.ndarray:
    """``(M, A, D)`` gain matrices ``G_j`` (eq. 21) of a field linear in the command at
    ``positions (M, D)``: the field's vectorized ``all_gains`` when it has one, else
    ``gains`` object by object."""
    if hasattr(field, "all_gains"):
        return np.asarray(field.all_gains(positions))
    return np.stack([field.gains(j, p) for j, p in enumerate(positions)])


def field_class(model: str, path: str | None = None) -> Any:
    """The class of a field model: a built-in name or ``"package.module:ClassName"``.

    ``path`` is a folder searched first for a plugin's module (a scenario's ``[field]
    path``, by default the scenario file's folder); it is added to ``sys.path``.

    Raises
    ------
    ValueError
        When the module cannot be imported or has no such class (plain words).
    """
    target = BUILTIN_FIELDS.get(model, model)
    if ":" not in target:
        known = ", ".join(sorted(BUILTIN_FIELDS))
        raise ValueError(f"unknown field model {model!r} (built in: {known}; a plugin is "
                         f"given as \"package.module:ClassName\")")
    module_name, _, class_name = target.partition(":")
    added = bool(path) and model not in BUILTIN_FIELDS and path not in sys.path
    if added:
        sys.path.insert(0, str(path))  # for this import only; the module stays cached
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # any import failure of a user's module
        raise ValueError(f"cannot import module {module_name!r} of field model {model!r}: "
                         f"{type(exc).__name__}: {exc}") from None
    finally:
        if added and str(path) in sys.path:
            sys.path.remove(str(path))
    cls = getattr(module, class_name, None)
    if cls is None or not isinstance(cls, type):
        raise ValueError(f"module {module_name!r} has no class {class_name!r}")
    if not hasattr(cls, "from_scenario"):
        raise ValueError(f"{target} is not a force field: it has no from_scenario()")
    return cls


def build_actuators(scenario: Scenario) -> ActuatorArray:
    """The actuator array of a scenario: an explicit list of positions, or a grid."""
    p = scenario.platform
    if p.actuators is not None:
        return ActuatorArray.from_positions(p.actuators, bounds=p.command_bounds)
    assert p.grid is not None  # validated: a grid or an actuator list
    return ActuatorArray.grid(p.grid[0], p.grid[1], p.pitch, origin=p.origin,
                              bounds=p.command_bounds)


def build_body(o: Any, dim: int) -> Body:
    """The body dynamics of one object spec (``body`` key of ``[[objects]]``)."""
    if o.body in ("rolling", "point"):
        return PointMass(o.effective_mass, dim=dim)
    if o.body == "drag":
        return DragMass(o.mass, o.drag, dim=dim)
    if o.body == "overdamped":
        return Overdamped(o.drag, dim=dim)
    raise ValueError(f"unknown body {o.body!r}")


def build_model(scenario: Scenario) -> Model:
    """The platform model a scenario describes."""
    actuators = build_actuators(scenario)
    cls = field_class(scenario.field.model, scenario.field.params.get("path"))
    field = cls.from_scenario(scenario, actuators)
    if field.dim != scenario.dim:
        raise ValueError(f"field {scenario.field.model!r} is {field.dim}-D, the scenario "
                         f"{scenario.dim}-D")
    bodies = tuple(build_body(o, scenario.dim) for o in scenario.objects)
    return Model(actuators=actuators, field=field, bodies=bodies)
