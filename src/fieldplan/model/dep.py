"""Dielectrophoresis (DEP) on an electrode array: a field QUADRATIC in the commands.

The time-averaged DEP force on a small dielectric sphere in an AC field is (Jones 1995,
eq. 3.10; Pethig 2010, eq. 9)

    F = Gamma grad |E_rms|^2,    Gamma = 2 pi eps_m r^3 Re[K(omega)],

with ``eps_m`` the medium's permittivity, ``r`` the particle's radius and ``K`` the
Clausius-Mossotti factor (``-0.5 <= Re K <= 1``; negative for negative DEP, nDEP, which
pushes particles away from strong fields). The field of the array is the superposition of
the electrodes' fields, ``E(p) = sum_k v_k E_k(p)``, and each electrode is modelled as a
small regularized source in the electrode plane ``z = 0``:

    E_k(p) = V0 a r / (|r|^2 + a^2)^(3/2),    r = p3 - X_k3  (3-vectors, m),

``V0`` the RMS voltage at full command, ``a`` the electrode size (it removes the
singularity of a point source), ``p3 = (x, y, height)`` in 2D and the particle's own
position in 3D, ``X_k3`` the electrode's position (``z = 0`` in 2D).

Assumptions, all stated here once:

- quasi-static (electrostatic) fields: the electrodes are small against the wavelength;
- point-dipole approximation: the particle is small against the field's length scales
  (``r`` against ``a`` and ``height``), no higher multipoles;
- in-phase commands: every electrode is driven at one frequency with phase 0 or 180
  degrees, so the command ``v_k in [-1, 1]`` is a signed amplitude and ``|E|^2`` is a
  quadratic form ``v^T Q(p) v`` (no travelling-wave / twDEP term);
- the particles do not perturb the field (no particle-particle or particle-electrode
  interaction), and the medium is linear and homogeneous: all of its properties are
  lumped into ``Gamma``;
- in 2D the particle stays at ``height`` above the electrodes (gravity, buoyancy and the
  vertical DEP force balance); only the in-plane force components are used.

The force is ``F = 2 Gamma J_E(p)^T E(p)`` with ``J_E = dE/dp`` (symmetric here), derived
analytically below, in NumPy and in CasADi alike. Shapes: ``position (D,)``, ``command
(A,)``, ``force (D,)``; electrodes ``(A, 3)`` after lifting to 3D.

Defaults are for ~10 um polystyrene beads in water on an array with a ~100 um pitch:
``voltage = 3 V`` RMS, ``electrode_size = 50 um`` (half the pitch, so that the fields of
neighbouring electrodes overlap), ``height = 30 um`` (an nDEP-levitated bead), relative
permittivity 78 and ``Re K = -0.47`` (polystyrene, eps_r 2.5, well above the crossover
frequency), so ``Gamma = -2.55e-25 F m^2`` for ``r = 5 um``; the peak force of one
electrode at full command is 2.0 pN (at 50 um from its axis), which moves a bead with
Stokes drag ``6 pi mu r = 9.4e-8 N s/m`` (water, ``mu = 1 mPa s``) at ~22 um/s.

Sources: T. B. Jones, *Electromechanics of Particles*, Cambridge 1995, ch. 3; R. Pethig,
"Dielectrophoresis: status of the theory, technology, and applications", Biomicrofluidics
4, 022811 (2010); H. Morgan and N. G. Green, *AC Electrokinetics*, RSP 2003 (polystyrene
beads, nDEP, K ~ -0.5 at high frequency).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from .actuators import ActuatorArray

if TYPE_CHECKING:  # the model is built from a scenario; it never imports one
    from ..scenario import Scenario

#: Vacuum permittivity, F/m.
EPS0 = 8.8541878128e-12
#: ``[field]`` keys and their defaults (SI units).
FIELD_DEFAULTS = {
    "voltage": 3.0,  # V (RMS) at full command
    "electrode_size": 50e-6,  # m, about half the pitch
    "height": 30e-6,  # m, particle center above the electrode plane (2D)
    "permittivity": 78.0,  # relative permittivity of the medium (water)
    "clausius_mossotti": -0.47,  # Re K of polystyrene in water (nDEP)
}
#: Per-object keys (``[[objects]] field = {...}``).
OBJECT_KEYS = ("gamma", "clausius_mossotti")


def _number(table: Mapping[str, Any], key: str, where: str, default: float) -> float:
    value = table.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{where}.{key}: must be a number, not {type(value).__name__}")
    try:
        number = float(value)
    except OverflowError:
        number = math.inf
    if not math.isfinite(number) or abs(number) > 1e100:
        raise ValueError(f"{where}.{key}: must be a finite number")
    return number


@dataclass(frozen=True)
class DielectrophoresisField:
    """DEP on an electrode array, ``F = Gamma grad |sum_k v_k E_k(p)|^2`` (module docstring).

    Attributes
    ----------
    actuators
        Electrode positions (in the plane ``z = 0`` in 2D) and command bounds, which must be
        symmetric (``[-u, u]``): a command is a signed amplitude.
    gamma
        ``(M,)`` DEP prefactor ``2 pi eps_m r^3 Re K`` per object, F m^2 (N m^3 / V^2).
    voltage
        ``V0``, RMS volts at unit command.
    electrode_size
        ``a``, m.
    height
        Height of the particles' centers above the electrode plane in 2D, m (in 3D the
        particle's own ``z``; there it only sets :meth:`force_scale`).
    """

    actuators: ActuatorArray
    gamma: np.ndarray
    voltage: float = FIELD_DEFAULTS["voltage"]
    electrode_size: float = FIELD_DEFAULTS["electrode_size"]
    height: float = FIELD_DEFAULTS["height"]
    name: str = "dielectrophoresis"
    linear_in_command: bool = False

    @property
    def description(self) -> str:
        """One line on the physics."""
        return ("dielectrophoresis on an electrode array: F = Gamma grad |sum_k v_k E_k|^2, "
                "quadratic in v (quasi-static point dipole, in-phase commands)")

    @property
    def dim(self) -> int:
        """Workspace dimension ``D``."""
        return int(self.actuators.positions.shape[1])

    @classmethod
    def from_scenario(cls, scenario: Scenario, actuators: ActuatorArray) -> DielectrophoresisField:
        """The field of ``[field] model = "dielectrophoresis"``.

        ``[field]`` keys: ``voltage`` (V RMS), ``electrode_size`` (m), ``height`` (m),
        ``permittivity`` (relative, of the medium) and ``clausius_mossotti`` (default
        ``Re K``). Per object ``field = {gamma = ...}`` (F m^2) or ``field =
        {clausius_mossotti = ...}``; otherwise ``Gamma = 2 pi eps0 eps_r r^3 Re K`` from
        the object's radius.
        """
        params = dict(scenario.field.params)
        unknown = sorted(set(params) - set(FIELD_DEFAULTS))
        if unknown:
            raise ValueError(f"field.{unknown[0]}: unknown key of the dielectrophoresis field "
                             f"(allowed: {', '.join(sorted(FIELD_DEFAULTS))})")
        val = {k: _number(params, k, "field", d) for k, d in FIELD_DEFAULTS.items()}
        for key in ("voltage", "electrode_size", "height", "permittivity"):
            if not val[key] > 0:
                raise ValueError(f"field.{key}: must be positive, got {val[key]:g}")
        _check_cm(val["clausius_mossotti"], "field.clausius_mossotti")
        lo, hi = actuators.lower, actuators.upper
        if not math.isclose(lo, -hi, rel_tol=1e-12, abs_tol=1e-15):
            raise ValueError(
                f"platform.command_bounds: the dielectrophoresis field takes signed amplitudes "
                f"(phase 0 or 180 degrees) and needs symmetric bounds such as [-1, 1], got "
                f"[{lo:g}, {hi:g}]")
        gammas = []
        for j, o in enumerate(scenario.objects):
            where = f"objects[{j}].field"
            extra = sorted(set(o.field) - set(OBJECT_KEYS))
            if extra:
                raise ValueError(f"{where}.{extra[0]}: unknown key (allowed: "
                                 f"{', '.join(OBJECT_KEYS)})")
            if "gamma" in o.field and "clausius_mossotti" in o.field:
                raise ValueError(f"{where}.gamma: give gamma or clausius_mossotti, not both")
            if "gamma" in o.field:
                g = _number(o.field, "gamma", where, 0.0)
                if g == 0.0:
                    raise ValueError(f"{where}.gamma: must not be zero")
            else:
                k = _number(o.field, "clausius_mossotti", where, val["clausius_mossotti"])
                _check_cm(k, f"{where}.clausius_mossotti")
                try:
                    g = 2.0 * math.pi * EPS0 * val["permittivity"] * o.radius**3 * k
                except OverflowError:
                    g = math.inf
            if not math.isfinite(g):
                raise ValueError(f"objects[{j}].radius: too large for a finite DEP force")
            gammas.append(g)
        return cls(actuators=actuators, gamma=np.array(gammas), voltage=val["voltage"],
                   electrode_size=val["electrode_size"], height=val["height"])

    # ------------------------------------------------------------------ geometry

    def _electrodes3(self) -> np.ndarray:
        """``(A, 3)`` electrode positions in 3D (``z = 0`` for a 2D array)."""
        pos = self.actuators.positions
        if pos.shape[1] == 3:
            return pos
        return np.hstack([pos, np.zeros((len(pos), 1))])

    # ------------------------------------------------------------------ numeric

    def field_at(self, position: np.ndarray, command: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``E (3,)`` in V/m and ``J_E E (3,)`` in V^2/m^3 at one position."""
        p = np.asarray(position, dtype=float).ravel()
        p3 = p if self.dim == 3 else np.array([p[0], p[1], self.height])
        v = np.asarray(command, dtype=float).ravel()
        r = p3[None, :] - self._electrodes3()  # (A, 3)
        s = np.einsum("ad,ad->a", r, r) + self.electrode_size**2
        c = self.voltage * self.electrode_size
        w1 = v * s**-1.5
        w2 = v * s**-2.5
        e = c * (r.T @ w1)
        je = c * (np.sum(w1) * e - 3.0 * r.T @ (w2 * (r @ e)))
        return e, je

    def force(self, j: int, position: np.ndarray, command: np.ndarray) -> np.ndarray:
        """Force ``(D,)`` on object ``j``, N: ``2 Gamma J_E E`` (its in-plane part in 2D)."""
        _, je = self.field_at(position, command)
        return 2.0 * float(self.gamma[j]) * je[: self.dim]

    def gains(self, j: int, position: np.ndarray) -> np.ndarray:
        """Not defined: the force is quadratic in the command."""
        raise NotImplementedError("the dielectrophoresis force is quadratic in the command; "
                                  "it has no gain matrix")

    def force_scale(self, j: int) -> float:
        """Peak force of one electrode at full command on object ``j`` at ``height``, N.

        ``|E_k|^2 = V0^2 a^2 q / s^3`` with ``q = rho^2 + h^2``, ``s = q + a^2``; the
        in-plane (2D) or full (3D) gradient is maximized over the distance ``rho`` from
        the electrode's axis on a fine grid (a one-dimensional, smooth function).
        """
        a, h = self.electrode_size, self.height
        vmax = max(abs(self.actuators.lower), abs(self.actuators.upper))
        rho = np.linspace(0.0, 10.0 * max(a, h), 4001)
        q = rho**2 + h**2
        s = q + a * a
        # d/drho [q / s^3] = 2 rho (s - 3 q) / s^4, d/dz: the same with z = h for rho
        lever = rho if self.dim == 2 else np.sqrt(q)
        grad = 2.0 * lever * (s - 3.0 * q) / s**4
        return float(abs(self.gamma[j]) * (self.voltage * a * vmax) ** 2 * np.max(np.abs(grad)))

    # ------------------------------------------------------------------ symbolic

    def force_sym(self, j: int, position: Any, command: Any) -> Any:
        """Symbolic force ``(D, 1)``: the same formula as :meth:`force` on CasADi symbols."""
        a_count = self.actuators.count
        pos = ca.reshape(position, self.dim, 1)
        p3 = pos if self.dim == 3 else ca.vertcat(pos[0], pos[1], self.height)
        r = ca.repmat(p3.T, a_count, 1) - ca.DM(self._electrodes3())  # (A, 3)
        s = ca.sum2(r * r) + self.electrode_size**2
        v = ca.reshape(command, a_count, 1)
        c = self.voltage * self.electrode_size
        w1 = v * s**-1.5
        w2 = v * s**-2.5
        e = c * ca.mtimes(r.T, w1)
        je = c * (ca.sum1(w1) * e - 3.0 * ca.mtimes(r.T, w2 * ca.mtimes(r, e)))
        return 2.0 * float(self.gamma[j]) * je[: self.dim]


def _check_cm(k: float, key: str) -> None:
    if not -0.5 <= k <= 1.0 or k == 0.0:
        raise ValueError(f"{key}: the real part of the Clausius-Mossotti factor lies in "
                         f"[-0.5, 1] and is not zero, got {k:g}")
