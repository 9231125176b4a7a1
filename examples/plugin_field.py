"""A user-defined force field in one file: springs of short reach towards each actuator.

Select it with ``[field] model = "plugin_field:SpringField"``; the module is looked up in
the scenario file's folder (or ``[field] path``). The force is linear in the command:

    F(p, v) = sum_k v_k kappa (X_k - p) exp(-|X_k - p|^2 / (2 w^2)),

``kappa`` (N/m at unit command) from ``[field] stiffness``, ``w`` (m) from ``[field] reach``.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np


@dataclass(frozen=True)
class SpringField:
    """Gaussian-weighted springs towards the actuators, linear in the command."""

    actuators: object  # fieldplan.model.ActuatorArray
    stiffness: float
    reach: float
    name: str = "spring"
    linear_in_command: bool = True

    @classmethod
    def from_scenario(cls, scenario, actuators):
        p = scenario.field.params  # [field] keys but model ("path": the plugin's folder)
        for key in p:
            if key not in ("stiffness", "reach", "path"):
                raise ValueError(f"field.{key}: unknown key (allowed: reach, stiffness)")
        try:
            k, w = float(p.get("stiffness", 1.0)), float(p.get("reach", scenario.platform.pitch))
        except (TypeError, ValueError, OverflowError):
            raise ValueError("field.stiffness and field.reach must be numbers") from None
        if not (0 < k < 1e100 and 0 < w < 1e100):
            raise ValueError("field.stiffness and field.reach must be positive and finite")
        return cls(actuators, k, w)

    @property
    def dim(self):
        return int(self.actuators.positions.shape[1])

    @property
    def description(self):
        return "springs towards each actuator, reach w (Gaussian), linear in v"

    def force_scale(self, j):  # peak of kappa d exp(-d^2 / 2 w^2), at d = w
        vmax = max(abs(self.actuators.lower), abs(self.actuators.upper))
        return self.stiffness * self.reach * np.exp(-0.5) * vmax

    def gains(self, j, position):  # (A, D)
        diff = self.actuators.positions - np.asarray(position, dtype=float)[None, :]
        w = np.exp(-np.sum(diff**2, axis=1) / (2 * self.reach**2))
        return self.stiffness * diff * w[:, None]

    def force(self, j, position, command):  # (D,)
        return self.gains(j, position).T @ np.asarray(command, dtype=float)

    def force_sym(self, j, position, command):  # (D, 1)
        a = self.actuators.count
        diff = ca.DM(self.actuators.positions) - ca.repmat(ca.reshape(position, 1, self.dim), a, 1)
        w = ca.exp(-ca.sum2(diff * diff) / (2 * self.reach**2))
        return ca.mtimes((self.stiffness * diff * ca.repmat(w, 1, self.dim)).T, command)
