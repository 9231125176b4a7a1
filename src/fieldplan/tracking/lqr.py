"""The LQR tracking gain of paper III.B (eq. 29: ``u = u* - K (x_hat - x*)``).

Which input the LQR is designed for
-----------------------------------
The paper gives ``Q = diag(2, 3, 2, 3)`` and ``R = diag(2, 2)`` but not the model they weigh.
Two readings are implemented (``ControllerSettings.lqr_input``):

``"force"`` (default): the ball model of paper eqs. (15)-(16) as it stands, in SI units like
every quantity of the paper: state ``(x, vx, y, vy)`` in m and m/s, input the force ``u_j`` in
N on the effective mass ``m_e = 7/5 m`` in kg, discretized with a zero-order hold at ``Ts``::

    x[n+1] = A x[n] + B u[n],   A = [[1, Ts], [0, 1]],   B = [[Ts^2 / 2], [Ts]] / m_e  (per axis)

so ``K`` is in N/m and N s/m and eq. (29)'s output is directly "the outputted force, passed to
the inner control loop". For a 10 mm ball (``m_e`` = 5.87 g) ``K = [0.40 N/m, 0.49 N s/m]``
per axis: a fast velocity loop (discrete pole 0.16, ~180 rad/s) around a slow position loop
(~0.8 rad/s). This is the reading that holds the planned speed against the damping and
rolling resistance the planner's model leaves out. Measured on the planner's paper examples
under the command line's default mismatch (``fieldplan track``, seed 0): single_ball NRMSE
4.7 % with this gain, 33 % with the per-unit-mass gain below, 41 % with feedforward alone;
rearrange8 4.3 %, 40 % and 50 %. Without mismatch (noise and delay only) 0.2 % and 0.24 %.

``"acceleration"``: the per-unit-mass double integrator (``B`` without ``1 / m_e``); ``K`` maps
the state error to an acceleration and the force is ``m_e K e``. This gain is independent of
the length unit and of the mass, but with the paper's weights it is ``K = [0.99 s^-2,
1.86 s^-1]`` (poles near ``-0.94 +- 0.35j`` rad/s): too weak to matter within a 1-2 s plan
(on a synthetic 1 s move the reference simulation's damping costs 23 % NRMSE with it,
28 % with feedforward alone). It is kept for comparison.

The fast velocity loop of the ``"force"`` reading does not tolerate measurement delay: with
one sample of camera delay the loop's spectral radius is 1.01-1.03 (unstable) for every filter
constant tried; :class:`~fieldplan.tracking.tracker.Tracker` therefore predicts the delayed
estimate forward (``ControllerSettings.delay_compensation``), which the command line sets to
the stated delay.

Other bodies (:func:`body_model`, :func:`body_gain`), each discretized with a zero-order hold
at ``Ts`` and weighted with the same ``Q`` blocks and ``R``:

- drag mass ``m x'' = F - gamma x'``: per axis ``A = [[0, 1], [0, -gamma/m]]``,
  ``B = [0, 1/m]`` (matrix exponential), ``Q = diag(q0, q1)`` per axis, ``R = r``;
- overdamped ``gamma x' = F``: the state is the position only, ``x[n+1] = x[n] + Ts u /
  gamma``; ``Q = q0`` (the position block of the paper's ``Q``), ``R = r``. The gain is
  returned in the ``(D, 2D)`` layout with zero velocity columns, so the velocity estimate
  never enters. ``"acceleration"`` designs per unit drag (the input is a velocity) and
  multiplies by ``gamma``, as the point mass's designs per unit mass. With the ``"force"``
  reading and a microscopic drag the position loop is near deadbeat (force is cheap in N).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.linalg


def double_integrator(
    sample_time: float, dim: int = 2, mass: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretization ``(A, B)`` of ``D`` decoupled double integrators.

    The state is interleaved ``(x, vx, y, vy[, z, vz])`` (:mod:`fieldplan.notation`) and the
    input ``(D,)`` is a force on ``mass`` (``mass = 1``: an acceleration).
    """
    ts = float(sample_time)
    a1 = np.array([[1.0, ts], [0.0, 1.0]])
    b1 = np.array([[ts * ts / 2.0], [ts]]) / mass
    a = np.kron(np.eye(dim), a1)
    b = np.kron(np.eye(dim), b1)
    return a, b


def dlqr(
    a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Discrete-time LQR: ``K = (R + B^T P B)^-1 B^T P A`` with ``P`` from SciPy's DARE solver.

    Returns
    -------
    K, P
        The gain ``(m, n)`` (control law ``u = -K x``) and the Riccati solution ``(n, n)``.
    """
    p = scipy.linalg.solve_discrete_are(a, b, q, r)
    k = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
    return k, p


def riccati_residual(
    a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray, p: np.ndarray
) -> float:
    """Largest entry of ``A^T P A - P - A^T P B (R + B^T P B)^-1 B^T P A + Q`` (0 at P*)."""
    bpa = b.T @ p @ a
    res = a.T @ p @ a - p - bpa.T @ np.linalg.solve(r + b.T @ p @ b, bpa) + q
    return float(np.max(np.abs(res)))


def tracking_gain(
    sample_time: float,
    dim: int = 2,
    q: tuple[float, float] = (2.0, 3.0),
    r: float = 2.0,
    lqr_input: str = "acceleration",
    effective_mass: float = 1.0,
) -> np.ndarray:
    """Force-feedback gain ``(D, 2D)`` of one ball: eq. (29) force ``= u* - K_F (x_hat - x*)``.

    Parameters
    ----------
    sample_time
        ``Ts``, s.
    dim
        ``D``.
    q, r
        Per-axis weights (``Q = diag(q0, q1, ...)``, ``R = r I``).
    lqr_input
        ``"acceleration"`` (design per unit mass, then multiply by ``effective_mass``) or
        ``"force"`` (design on the input force, N); see the module docstring.
    effective_mass
        ``m_e``, kg.

    Returns
    -------
    numpy.ndarray
        ``K_F`` in N/m and N s/m, so that the feedback *force* is ``-K_F e``.
    """
    qm = np.diag(np.tile(np.asarray(q, dtype=float), dim))
    rm = float(r) * np.eye(dim)
    if lqr_input == "acceleration":
        a, b = double_integrator(sample_time, dim)
        k, _ = dlqr(a, b, qm, rm)
        return effective_mass * k
    if lqr_input == "force":
        a, b = double_integrator(sample_time, dim, mass=effective_mass)
        k, _ = dlqr(a, b, qm, rm)
        return k
    raise ValueError(f"lqr_input must be 'acceleration' or 'force', not {lqr_input!r}")


def body_model(
    body: Any, sample_time: float, per_unit: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold ``(A, B)`` of one body's dynamics at ``Ts`` on the full interleaved
    state ``(2D,)`` under a force ``(D,)`` (an overdamped body's velocity rows are zero).

    ``per_unit``: design model per unit mass (or drag): ``B`` without the ``1 / m_e``
    (``1 / gamma``) factor.
    """
    kind = getattr(body, "kind", "")
    dim = int(getattr(body, "dim", 2))
    ts = float(sample_time)
    if kind == "point":
        return double_integrator(ts, dim, 1.0 if per_unit else float(body.effective_mass))
    if kind == "drag":
        m = float(body.effective_mass)
        rate = float(body.drag) / m
        cont = np.array(
            [[0.0, 1.0, 0.0], [0.0, -rate, 1.0 if per_unit else 1.0 / m], [0.0, 0.0, 0.0]]
        )
        e = scipy.linalg.expm(cont * ts)
        a1, b1 = e[:2, :2], e[:2, 2:]
        return np.kron(np.eye(dim), a1), np.kron(np.eye(dim), b1)
    if kind == "overdamped":
        gain = ts if per_unit else ts / float(body.drag)
        a1 = np.array([[1.0, 0.0], [0.0, 0.0]])
        b1 = np.array([[gain], [0.0]])
        return np.kron(np.eye(dim), a1), np.kron(np.eye(dim), b1)
    raise ValueError(f"no LQR design for body {kind!r} (known: point, drag, overdamped)")


def body_gain(
    body: Any,
    sample_time: float,
    q: tuple[float, float] = (2.0, 3.0),
    r: float = 2.0,
    lqr_input: str = "force",
) -> np.ndarray:
    """Force-feedback gain ``(D, 2D)`` of one body (eq. 29): the point mass as
    :func:`tracking_gain`, the drag mass and the overdamped body as in the module docstring.
    """
    kind = getattr(body, "kind", "")
    dim = int(getattr(body, "dim", 2))
    if lqr_input not in ("acceleration", "force"):
        raise ValueError(f"lqr_input must be 'acceleration' or 'force', not {lqr_input!r}")
    if kind == "point":
        return tracking_gain(sample_time, dim, q, r, lqr_input, float(body.effective_mass))
    per_unit = lqr_input == "acceleration"
    a, b = body_model(body, sample_time, per_unit)
    rm = float(r) * np.eye(dim)
    if kind == "drag":
        qm = np.diag(np.tile(np.asarray(q, dtype=float), dim))
        k, _ = dlqr(a, b, qm, rm)
        return float(body.effective_mass) * k if per_unit else k
    # overdamped: the position-only system
    pos = np.arange(0, 2 * dim, 2)
    k_pos, _ = dlqr(a[np.ix_(pos, pos)], b[pos], float(q[0]) * np.eye(dim), rm)
    k = np.zeros((dim, 2 * dim))
    k[:, pos] = float(body.drag) * k_pos if per_unit else k_pos
    return k
