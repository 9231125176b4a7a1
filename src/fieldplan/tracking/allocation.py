"""The inner loop: coil commands for all balls at once from their desired forces.

At every control step (paper III.B, "the inner control loop ... solving a constrained
least-squares problem")::

    minimize_v  || G(x)^T v - u_des ||^2 + lambda ||v||^2    subject to  lower <= v <= upper

with ``G(x)^T`` the ``(M D, A)`` stack of every ball's gain matrix (eq. 21) and ``u_des`` the
``(M D,)`` stack of the desired forces (eq. 29).

Scaling: forces are ~1e-2 N, so forces and gains are divided by
:attr:`AllocationProblem.force_scale`, the peak force of one coil at full command (~0.04 N for
a 10 mm Magman ball): the least-squares residual and ``lambda`` are then relative to what one
coil can do, and the Hessian's entries are of order one.

An :class:`Allocator` is a small protocol: constructed once per problem size, it keeps its
solver workspace and warm-starts each step from the last. :func:`allocate` wraps any of
them with the parts that do not depend on the solver: timing, the achieved force, and the
saturation test. Implementations shipped: :class:`DaqpAllocator` (default, a dual active-set
solver, warm-started from the previous active set) and :class:`BvlsAllocator` (SciPy's bounded
variable least squares, the reference).

Why DAQP (``python benchmarks/bench_allocation.py``: 8 balls on 64 coils, 400 consecutive
control-loop-like steps, a third of them saturated, medians on this project's 2-core machine):
DAQP warm-started 0.10 ms (cold 0.12 ms), proxsuite 0.16 ms at its default tolerances
(0.21 ms at 1e-9), OSQP 0.32 ms at its defaults (3.4-4.5 ms at 1e-8), SciPy's BVLS 5-6 ms.
DAQP is the fastest and, as an active-set method, returns the QP's exact solution (no bound
violation, KKT residual ~1e-12, objective equal to the BVLS reference's to 1e-12), while
OSQP at its defaults violates the bounds by 1e-3 and misses the optimum by a wide margin, and
proxsuite violates them by 1e-5. BVLS is exact but 50 times slower and has no warm start: it
is the reference of the contract test.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from ..model import Model, MonopoleField


class AllocationError(RuntimeError):
    """The allocation solver failed (not: the desired forces were not attainable)."""


@dataclass(frozen=True)
class AllocationProblem:
    """Size, bounds and scaling of the allocation QP.

    Attributes
    ----------
    n_actuators
        ``A``.
    n_objects
        ``M``.
    dim
        ``D``.
    lower, upper
        Command bounds (paper eq. 22).
    regularization
        ``lambda`` in the scaled problem (forces in units of ``force_scale``).
    force_scale
        N; forces and gains are divided by it.
    """

    n_actuators: int
    n_objects: int
    dim: int
    lower: float
    upper: float
    regularization: float = 1e-6
    force_scale: float = 1.0

    @classmethod
    def for_model(cls, model: Model, regularization: float = 1e-6) -> AllocationProblem:
        """The problem of a platform model; ``force_scale`` is the largest peak force of one
        actuator at full command over the objects (``field.force_scale``; for the monopole
        at the distance ``b / sqrt(5)`` of a coil's axis)."""
        field = model.field
        if isinstance(field, MonopoleField):
            c = np.asarray(field.c, dtype=float)
            b = np.asarray(field.b, dtype=float)
            peak = c * (b / math.sqrt(5)) / (1.2 * b * b) ** 3 * abs(model.actuators.upper)
        else:
            peak = np.array([float(field.force_scale(j)) for j in range(len(model.bodies))])
        return cls(
            n_actuators=model.actuators.count,
            n_objects=len(model.bodies),
            dim=model.dim,
            lower=float(model.actuators.lower),
            upper=float(model.actuators.upper),
            regularization=regularization,
            force_scale=float(np.max(peak)) if peak.size else 1.0,
        )

    def scaled(self, gains: np.ndarray, desired: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The scaled least-squares data ``(Gs (M D, A), us (M D,))`` of ``gains (M, A, D)``
        and ``desired (M, D)``."""
        g = np.asarray(gains, dtype=float)
        gt = np.transpose(g, (0, 2, 1)).reshape(-1, g.shape[1]) / self.force_scale
        return gt, np.asarray(desired, dtype=float).reshape(-1) / self.force_scale

    def objective(self, gains: np.ndarray, desired: np.ndarray, commands: np.ndarray) -> float:
        """The scaled objective ``||Gs v - us||^2 + lambda ||v||^2``."""
        gt, us = self.scaled(gains, desired)
        r = gt @ commands - us
        return float(r @ r + self.regularization * commands @ commands)

    def kkt_residual(self, gains: np.ndarray, desired: np.ndarray, commands: np.ndarray) -> float:
        """Largest violation of the box-QP optimality conditions (scaled): the gradient must
        be zero on free commands, >= 0 at the lower and <= 0 at the upper bound."""
        gt, us = self.scaled(gains, desired)
        v = np.asarray(commands, dtype=float)
        grad = 2.0 * (gt.T @ (gt @ v - us) + self.regularization * v)
        span = self.upper - self.lower
        at_lo = v <= self.lower + 1e-9 * span
        at_hi = v >= self.upper - 1e-9 * span
        viol = np.abs(grad)
        viol[at_lo] = np.maximum(-grad[at_lo], 0.0)
        viol[at_hi] = np.maximum(grad[at_hi], 0.0)
        return float(viol.max(initial=0.0))


@runtime_checkable
class Allocator(Protocol):
    """A bounded least-squares solver for :class:`AllocationProblem`, set up once.

    Attributes
    ----------
    name
        Registry name.
    warm_start
        True when a solve starts from the previous one.
    problem
        The problem it was set up for.
    """

    name: ClassVar[str]
    warm_start: ClassVar[bool]
    problem: AllocationProblem

    def solve(self, gains: np.ndarray, desired: np.ndarray) -> np.ndarray:
        """Commands ``(A,)`` for gains ``(M, A, D)`` and desired forces ``(M, D)``, N.

        Raises
        ------
        AllocationError
            When the solver reports a failure.
        """
        ...


class DaqpAllocator:
    """DAQP (dual active-set QP), set up once, updated and warm-started every step.

    ``0.5 v^T H v + f^T v`` with ``H = Gs^T Gs + lambda I`` and ``f = -Gs^T us`` under simple
    bounds; each :meth:`solve` updates ``H`` and ``f`` and keeps the previous active set as
    the starting guess.

    ``H`` is a rank-``M D`` matrix plus ``lambda I``: its condition number is ~1 / lambda, and
    DAQP's progress test sometimes reports cycling (exit flag -2) on it when it is only slow
    (about 1 in 600 random single-ball instances at lambda = 1e-6). A failed solve is retried
    from a fresh setup with that test relaxed (``cycle_tol = 1000``, ``progress_tol = 1e-20``),
    which solves it; should that fail too, the step falls back to :class:`BvlsAllocator`
    and :attr:`fallbacks` counts it.
    """

    name: ClassVar[str] = "daqp"
    warm_start: ClassVar[bool] = True
    #: DAQP settings of the retry after a failure.
    RETRY_SETTINGS: ClassVar[dict[str, float]] = {"cycle_tol": 1000, "progress_tol": 1e-20}

    def __init__(self, problem: AllocationProblem) -> None:
        import daqp  # a hard dependency; imported here to keep module import light

        self.problem = problem
        self._daqp = daqp
        n = problem.n_actuators
        self._eye = problem.regularization * np.eye(n)
        self._a = np.zeros((0, n))
        self._upper = np.full(n, problem.upper)
        self._lower = np.full(n, problem.lower)
        self._model: Any = None
        self._fallback: BvlsAllocator | None = None
        self.iterations = 0
        self.retries = 0
        self.fallbacks = 0

    def _setup(self, h: np.ndarray, f: np.ndarray, settings: dict[str, float] | None) -> None:
        model = self._daqp.Model()
        if settings:
            model.settings = settings
        flag, _ = model.setup(h, f, self._a, self._upper, self._lower)
        if flag < 0:
            raise AllocationError(f"DAQP setup failed (exit flag {flag})")
        self._model = model

    def solve(self, gains: np.ndarray, desired: np.ndarray) -> np.ndarray:
        gt, us = self.problem.scaled(gains, desired)
        h = gt.T @ gt + self._eye
        f = -(gt.T @ us)
        if self._model is None or self._model.update(H=h, f=f) < 0:
            self._setup(h, f, None)
        x, _, flag, info = self._model.solve()
        if flag < 1:
            self.retries += 1
            self._setup(h, f, self.RETRY_SETTINGS)
            x, _, flag, info = self._model.solve()
            self._model = None  # the next step starts afresh with the default settings
        if flag < 1:
            self.fallbacks += 1
            if self._fallback is None:
                self._fallback = BvlsAllocator(self.problem)
            return self._fallback.solve(gains, desired)
        self.iterations = int(info["iterations"])
        return np.clip(np.asarray(x, dtype=float), self.problem.lower, self.problem.upper)


class BvlsAllocator:
    """SciPy's bounded-variable least squares (``lsq_linear(method="bvls")``): the reference.

    Solves ``min || [Gs; sqrt(lambda) I] v - [us; 0] ||`` from scratch at each call.
    """

    name: ClassVar[str] = "bvls"
    warm_start: ClassVar[bool] = False

    def __init__(self, problem: AllocationProblem) -> None:
        self.problem = problem
        n = problem.n_actuators
        self._reg = math.sqrt(problem.regularization) * np.eye(n)
        self._zeros = np.zeros(n)
        self.iterations = 0

    def solve(self, gains: np.ndarray, desired: np.ndarray) -> np.ndarray:
        from scipy.optimize import lsq_linear

        gt, us = self.problem.scaled(gains, desired)
        res = lsq_linear(
            np.vstack([gt, self._reg]),
            np.concatenate([us, self._zeros]),
            bounds=(self.problem.lower, self.problem.upper),
            method="bvls",
            tol=1e-12,
        )
        if res.status < 1:
            raise AllocationError(f"BVLS failed: {res.message}")
        self.iterations = int(res.nit)
        return np.clip(res.x, self.problem.lower, self.problem.upper)


#: Every shipped allocator by name.
ALLOCATORS: dict[str, type] = {"daqp": DaqpAllocator, "bvls": BvlsAllocator}


def make_allocator(name: str, problem: AllocationProblem) -> Allocator:
    """An allocator from :data:`ALLOCATORS`, set up for ``problem``."""
    try:
        cls = ALLOCATORS[name]
    except KeyError:
        raise ValueError(f"unknown allocator {name!r} (known: {', '.join(ALLOCATORS)})") from None
    return cls(problem)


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
