"""The inner loop: coil commands for all balls at once from their desired forces.

At every control step (paper III.B, "the inner control loop ... solving a constrained
least-squares problem") the tracker solves the bounded least-squares problem of
:mod:`fieldplan.model.allocation` (``min ||G(x)^T v - u_des||^2 + lambda ||v||^2`` under the
command bounds, DAQP set up once and warm-started). This module adds what belongs to the
control loop: :func:`allocate` (timing, the achieved force and the saturation test) and the
linearization of fields that are not linear in the command (:func:`allocate_nonlinear`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..model.allocation import (
    ALLOCATORS,
    AllocationError,
    AllocationProblem,
    Allocator,
    BvlsAllocator,
    DaqpAllocator,
    make_allocator,
)

__all__ = [
    "ALLOCATORS",
    "Allocation",
    "AllocationError",
    "AllocationProblem",
    "Allocator",
    "BvlsAllocator",
    "DaqpAllocator",
    "ForceLinearization",
    "allocate",
    "allocate_nonlinear",
    "make_allocator",
]


@dataclass(frozen=True)
class Allocation:
    """The outcome of one allocation.

    Attributes
    ----------
    commands
        ``(A,)`` bounded commands.
    achieved
        ``(M, D)`` forces the commands produce under the model, N.
    error
        ``(M,)`` norm of achieved minus desired force per ball, N.
    saturated
        True when some ball's ``error`` exceeds ``rtol |u_des| + atol``: the desired forces
        were not attainable within the bounds (or only at a large regularization cost).
    seconds
        Wall time of the solver call, s.
    """

    commands: np.ndarray
    achieved: np.ndarray
    error: np.ndarray
    saturated: bool
    seconds: float


def allocate(
    allocator: Allocator,
    gains: np.ndarray,
    desired: np.ndarray,
    rtol: float = 0.02,
    atol: float = 1e-4,
) -> Allocation:
    """Solve one allocation and classify it (see :class:`Allocation`).

    Parameters
    ----------
    allocator
        Any :class:`Allocator`.
    gains
        ``(M, A, D)`` gain matrices at the positions chosen by the caller.
    desired
        ``(M, D)`` desired forces, N.
    rtol, atol
        Saturation tolerances (relative, and absolute in N; the absolute one is capped at
        0.25 % of the problem's ``force_scale``).
    """
    t0 = time.perf_counter()
    v = allocator.solve(gains, desired)
    seconds = time.perf_counter() - t0
    achieved = np.einsum("mad,a->md", gains, v)
    return _classify(allocator.problem, v, achieved, desired, rtol, atol, seconds)


def _classify(
    problem: AllocationProblem,
    v: np.ndarray,
    achieved: np.ndarray,
    desired: np.ndarray,
    rtol: float,
    atol: float,
    seconds: float,
) -> Allocation:
    desired = np.asarray(desired, dtype=float)
    err = np.linalg.norm(achieved - desired, axis=1)
    atol = min(atol, SATURATION_ATOL_CAP * problem.force_scale)
    saturated = bool(np.any(err > rtol * np.linalg.norm(desired, axis=1) + atol))
    return Allocation(
        commands=v, achieved=achieved, error=err, saturated=saturated, seconds=seconds
    )


#: Largest absolute saturation tolerance, as a fraction of ``force_scale``.
SATURATION_ATOL_CAP = 0.0025


class ForceLinearization:
    """Force and command Jacobian of every object, for fields not linear in the command.

    One CasADi Function per object, built once from the field's symbolic force::

        F_j(p, v), J_j(p, v) = dF_j/dv  (D, A)

    so that ``F_j(p, v0 + dv) ~ F_j(p, v0) + J_j dv``.
    """

    def __init__(self, field: Any, n_objects: int) -> None:
        import casadi as ca

        d, a = int(field.dim), int(field.actuators.count)
        p = ca.SX.sym("p", d)
        v = ca.SX.sym("v", a)
        self.functions = []
        for j in range(n_objects):
            f = field.force_sym(j, p, v)
            self.functions.append(ca.Function(f"FJ{j}", [p, v], [f, ca.jacobian(f, v)]))

    def evaluate(self, positions: np.ndarray, command: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Forces ``(M, D)`` and Jacobians ``(M, D, A)`` at ``positions (M, D)``, ``command``."""
        forces, jacs = [], []
        for j, fn in enumerate(self.functions):
            f, jac = fn(positions[j], command)
            forces.append(np.asarray(f, dtype=float).reshape(-1))
            jacs.append(np.asarray(jac, dtype=float))
        return np.stack(forces), np.stack(jacs)


def allocate_nonlinear(
    allocator: Allocator,
    linearization: ForceLinearization,
    positions: np.ndarray,
    desired: np.ndarray,
    start: np.ndarray,
    gauss_newton: int = 1,
    rtol: float = 0.02,
    atol: float = 1e-4,
    alternatives: tuple[np.ndarray, ...] = (),
    exhaustive: bool = False,
) -> Allocation:
    """The allocation of a field not linear in the command, by linearization.

    Around a command ``v0`` (``start``), ``F(p, v) ~ F(p, v0) + J (v - v0)``, so the same
    bounded least-squares QP as for a linear field is solved, in ``v`` with the gains
    ``J^T`` and the desired force ``u - F(p, v0) + J v0`` (equivalently: in ``dv = v - v0``
    with the bounds shifted by ``v0``); the allocator is warm-started from its last solve.
    ``gauss_newton`` further steps re-linearize at the new command. ``achieved`` is the
    field's true force at the final command. When that misses the desired force (saturated),
    the same is tried from each of ``alternatives`` (a linearization point where ``J`` is
    degenerate, e.g. ``v0 = 0`` of a field quadratic in ``v``, cannot produce any force) and
    the best command (least scaled residual) is kept; ``exhaustive`` tries every
    alternative anyway (off line: a field like ``G^T (v * v)`` cannot switch on an actuator
    whose command is zero at the linearization point, whatever the desired force).
    """
    t0 = time.perf_counter()
    problem = allocator.problem
    desired = np.asarray(desired, dtype=float)
    best: tuple[float, np.ndarray, np.ndarray] | None = None
    scale = problem.force_scale

    def cost(v: np.ndarray, forces: np.ndarray) -> float:
        r = (forces - desired) / scale
        return float(np.sum(r * r) + problem.regularization * v @ v)

    cap = min(atol, SATURATION_ATOL_CAP * scale)
    for v0 in (start, *alternatives):
        v = np.clip(np.asarray(v0, dtype=float), problem.lower, problem.upper)
        forces, jac = linearization.evaluate(positions, v)
        now = cost(v, forces)
        if best is None or now < best[0]:
            best = (now, v, forces)
        for _ in range(gauss_newton + 1):
            gains = np.transpose(jac, (0, 2, 1))  # (M, A, D)
            target = desired - forces + np.einsum("mda,a->md", jac, v)
            step = allocator.solve(gains, target) - v
            # the full Gauss-Newton step, shortened when that makes the true objective worse
            # (a shorter step that helps is taken; if none helps, the full one is, and the
            # best iterate seen is what is returned)
            tried = []
            for t in (1.0, 0.5, 0.25):
                trial = np.clip(v + t * step, problem.lower, problem.upper)
                f_t, j_t = linearization.evaluate(positions, trial)
                tried.append((cost(trial, f_t), trial, f_t, j_t))
                if tried[-1][0] <= now:
                    break
            pick = tried[-1] if tried[-1][0] <= now else tried[0]
            now, v, forces, jac = pick
            if now < best[0]:
                best = (now, v, forces)
        forces = best[2]
        miss = np.linalg.norm(forces - desired, axis=1)
        if not exhaustive and not np.any(miss > rtol * np.linalg.norm(desired, axis=1) + cap):
            break
    assert best is not None
    seconds = time.perf_counter() - t0
    return _classify(problem, best[1], best[2], desired, rtol, atol, seconds)
