"""The reduced Riccati recursion against a dense KKT solve of the same Newton system."""

from __future__ import annotations

import numpy as np
import pytest

from fieldplan.solvers.riccati_lq import InertiaError, LqProblem, solve_lq


def _random_problem(rng: np.random.Generator, n_st: int, nx: int, nf: int, na: int,
                    n_fixed: int, convex: bool = True) -> LqProblem:
    def sym(n: int, shift: float) -> np.ndarray:
        m = rng.normal(size=(n, n)) * 0.3
        return m @ m.T + shift * np.eye(n)

    Q = np.stack([sym(nx, 0.1 if convex else -3.0) for _ in range(n_st + 1)])
    fixed = np.zeros(nx, dtype=bool)
    fixed[rng.choice(nx, n_fixed, replace=False)] = True
    return LqProblem(
        Q=Q, q=rng.normal(size=(n_st + 1, nx)),
        S=rng.normal(size=(n_st, na, nx)) * 0.1, R=rng.uniform(1.0, 3.0, (n_st, na)),
        r=rng.normal(size=(n_st, na)),
        A=np.eye(nx) + 0.1 * rng.normal(size=(n_st, nx, nx)),
        G=rng.normal(size=(n_st, nf, na)), c=rng.normal(size=(n_st, nx)) * 0.1,
        gam=rng.normal(size=(nx, nf)), fixed=fixed, e=rng.normal(size=n_fixed) * 0.1,
    )


def _dense(pb: LqProblem) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Solve the KKT system of the same problem with a dense LU: dx, dv, lam, nu."""
    n_st, nx = pb.c.shape
    na = pb.R.shape[1]
    blk = na + nx  # variables of stage k: [dv_k, dx_{k+1}]
    nvar = n_st * blk
    iv = lambda k: slice(k * blk, k * blk + na)  # noqa: E731
    ix = lambda k: slice((k - 1) * blk + na, k * blk)  # noqa: E731  (dx_k, k >= 1)
    H = np.zeros((nvar, nvar))
    g = np.zeros(nvar)
    for k in range(n_st):
        H[iv(k), iv(k)] += np.diag(pb.R[k])
        g[iv(k)] += pb.r[k]
        if k >= 1:
            H[ix(k), ix(k)] += pb.Q[k]
            H[iv(k), ix(k)] += pb.S[k]
            H[ix(k), iv(k)] += pb.S[k].T
            g[ix(k)] += pb.q[k]
    H[ix(n_st), ix(n_st)] += pb.Q[n_st]
    g[ix(n_st)] += pb.q[n_st]
    fixed = np.flatnonzero(pb.fixed)
    ncon = n_st * nx + len(fixed)
    C = np.zeros((ncon, nvar))
    b = np.zeros(ncon)
    for k in range(n_st):  # A dx_k + B dv_k - dx_{k+1} = -c_k
        rows = slice(k * nx, (k + 1) * nx)
        if k >= 1:
            C[rows, ix(k)] = pb.A[k]
        C[rows, iv(k)] = pb.gam @ pb.G[k]
        C[rows, ix(k + 1)] = -np.eye(nx)
        b[rows] = -pb.c[k]
    C[n_st * nx:, ix(n_st)] = np.eye(nx)[fixed]
    b[n_st * nx:] = pb.e
    kkt = np.block([[H, C.T], [C, np.zeros((ncon, ncon))]])
    sol = np.linalg.solve(kkt, np.concatenate([-g, b]))
    z, mult = sol[:nvar], sol[nvar:]
    dx = np.zeros((n_st + 1, nx))
    dv = np.zeros((n_st, na))
    for k in range(n_st):
        dv[k] = z[iv(k)]
        dx[k + 1] = z[ix(k + 1)]
    # the multipliers of A dx + B dv - dx+ = -c: the cost-to-go's gradient P dx + p
    lam = mult[: n_st * nx].reshape(n_st, nx)
    nu = mult[n_st * nx:]
    return dx, dv, lam, nu


@pytest.mark.parametrize("n_fixed", [0, 3, 6])
def test_reduced_riccati_matches_dense_kkt(n_fixed: int) -> None:
    rng = np.random.default_rng(n_fixed)
    pb = _random_problem(rng, n_st=7, nx=6, nf=3, na=9, n_fixed=n_fixed)
    step = solve_lq(pb)
    dx, dv, lam, nu = _dense(pb)
    tol = 1e-8
    assert np.abs(step.dx - dx).max() < tol
    assert np.abs(step.dv - dv).max() < tol
    assert np.abs(step.lam - lam).max() < tol
    assert step.nu.shape == nu.shape
    assert np.all(np.abs(step.nu - nu) < tol)


def test_indefinite_stage_is_reported() -> None:
    rng = np.random.default_rng(5)
    pb = _random_problem(rng, n_st=6, nx=6, nf=3, na=9, n_fixed=0, convex=False)
    with pytest.raises(InertiaError):
        solve_lq(pb)
