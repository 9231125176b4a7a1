"""Benchmark of the allocation QP: coil commands for all balls at once from desired forces.

    python benchmarks/bench_allocation.py [--balls 8] [--steps 400] [--seed 0] [--repeat 3]

The problem is the tracker's (``fieldplan.tracking.allocation``): ``min ||G^T v - u||^2 +
lambda ||v||^2`` under ``0 <= v <= 1`` on the 8 x 8 Magman grid (64 coils), in the tracker's
scaling. The instances are a *sequence*, as in the control loop: every ball moves on a small
circle (the balls spread over the platform) and asks for a smoothly rotating force of
2-10 mN, so consecutive problems are close and warm starts matter; some steps ask for more
than the coils can give (saturated).

Candidates: the shipped allocators (``daqp`` warm-started, ``bvls``), DAQP solved cold each
step, and, when installed, OSQP (default tolerances, warm-started) and proxsuite (dense,
warm-started from the previous result). Each is checked against the BVLS reference: largest
bound violation, relative objective gap, and the box-QP KKT residual.

Prints a Markdown table; :func:`main` returns the rows. Kept out of the test suite.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from fieldplan.model import build_model
from fieldplan.tracking.allocation import (
    AllocationProblem,
    BvlsAllocator,
    DaqpAllocator,
)
from fieldplan.tracking.problems import demo_scenario


def instances(balls: int, steps: int, seed: int) -> tuple[AllocationProblem, Any, list[tuple]]:
    """A control-loop-like sequence of ``(gains (M, A, 2), desired (M, 2))``."""
    rng = np.random.default_rng(seed)
    moves = [((0.02 + 0.0175 * k, 0.02), (0.02 + 0.0175 * k, 0.15)) for k in range(balls)]
    scenario = demo_scenario("single", moves=moves)
    model = build_model(scenario)
    problem = AllocationProblem.for_model(model)
    # centres spread over the platform (a jittered 4-column layout), small circles
    cols = 4
    grid = np.array(
        [
            (
                0.025 + 0.0417 * (k % cols),
                0.03 + 0.12 * ((k // cols) % 2) + 0.01 * (k // (2 * cols)),
            )
            for k in range(balls)
        ]
    )
    centre = grid + rng.uniform(-0.005, 0.005, size=(balls, 2))
    radius = rng.uniform(0.005, 0.02, size=(balls, 1))
    omega = rng.uniform(0.5, 1.5, size=(balls, 1)) * rng.choice([-1, 1], size=(balls, 1))
    phase = rng.uniform(0, 2 * np.pi, size=(balls, 1))
    fmag = rng.uniform(0.002, 0.010, size=(balls, 1))
    fomega = rng.uniform(1.0, 3.0, size=(balls, 1))
    out = []
    for k in range(steps):
        t = 0.01 * k
        ang = omega * t + phase
        pos = centre + radius * np.hstack([np.cos(ang), np.sin(ang)])
        fang = fomega * t + phase
        force = fmag * np.hstack([np.cos(fang), np.sin(fang)])
        out.append((model.field.all_gains(pos), force))  # type: ignore[attr-defined]
    return problem, model, out


class DaqpCold:
    """DAQP without a workspace: ``daqp.solve`` from scratch every step."""

    name = "daqp (cold)"

    def __init__(self, problem: AllocationProblem) -> None:
        import daqp

        self.problem, self._daqp = problem, daqp
        n = problem.n_actuators
        self._a = np.zeros((0, n))
        self._lo, self._hi = np.full(n, problem.lower), np.full(n, problem.upper)
        self._reg = problem.regularization * np.eye(n)

    def solve(self, gains: np.ndarray, desired: np.ndarray) -> np.ndarray:
        gt, us = self.problem.scaled(gains, desired)
        x, _, flag, _ = self._daqp.solve(
            gt.T @ gt + self._reg, -(gt.T @ us), self._a, self._hi, self._lo
        )
        if flag < 1:
            raise RuntimeError(f"DAQP failed ({flag})")
        return np.asarray(x)


class Osqp:
    """OSQP at its default tolerances, set up once, ``update(Px, q)`` and warm-started."""

    name = "osqp (default tol)"

    def __init__(self, problem: AllocationProblem, eps: float | None = None) -> None:
        import osqp
        import scipy.sparse as sp

        self.problem = problem
        n = problem.n_actuators
        self._rows, self._cols = zip(*[(i, j) for j in range(n) for i in range(j + 1)], strict=True)
        self._p0 = sp.triu(sp.csc_matrix(np.ones((n, n))), format="csc")
        self._a = sp.identity(n, format="csc")
        self._lo, self._hi = np.full(n, problem.lower), np.full(n, problem.upper)
        self._reg = problem.regularization * np.eye(n)
        self._osqp = osqp
        self._solver: Any = None
        self._eps = eps
        if eps is not None:
            self.name = f"osqp (eps {eps:g})"

    def solve(self, gains: np.ndarray, desired: np.ndarray) -> np.ndarray:
        gt, us = self.problem.scaled(gains, desired)
        h = gt.T @ gt + self._reg
        q = -(gt.T @ us)
        px = h[self._rows, self._cols]
        if self._solver is None:
            p = self._p0.copy()
            p.data = px.copy()
            self._solver = self._osqp.OSQP()
            kw: dict[str, Any] = {"verbose": False, "warm_starting": True}
            if self._eps is not None:
                kw.update(eps_abs=self._eps, eps_rel=self._eps, polishing=True)
            self._solver.setup(p, q, self._a, self._lo, self._hi, **kw)
        else:
            self._solver.update(Px=px, q=q)
        res = self._solver.solve()
        if res.x is None or not np.all(np.isfinite(res.x)):
            raise RuntimeError(f"OSQP failed: {res.info.status}")
        return np.asarray(res.x)


class Proxsuite:
    """proxsuite's dense ProxQP with box constraints, warm-started from the previous result."""

    name = "proxsuite (dense)"

    def __init__(self, problem: AllocationProblem, eps: float | None = None) -> None:
        import proxsuite

        self.problem, self._px = problem, proxsuite
        self._eps = eps
        n = problem.n_actuators
        self._lo, self._hi = np.full(n, problem.lower), np.full(n, problem.upper)
        self._reg = problem.regularization * np.eye(n)
        self._qp: Any = None

    def solve(self, gains: np.ndarray, desired: np.ndarray) -> np.ndarray:
        gt, us = self.problem.scaled(gains, desired)
        h = gt.T @ gt + self._reg
        g = -(gt.T @ us)
        n = self.problem.n_actuators
        if self._qp is None:
            qp = self._px.proxqp.dense.QP(n, 0, 0, True)
            qp.settings.verbose = False
            if self._eps is not None:
                qp.settings.eps_abs = self._eps
                qp.settings.eps_rel = 0.0
            qp.init(h, g, None, None, None, None, None, self._lo, self._hi)
            qp.solve()
            # only now: asking for a warm start before there is a result crashes proxsuite 0.8
            qp.settings.initial_guess = self._px.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            self._qp = qp
        else:
            self._qp.update(H=h, g=g)
            self._qp.solve()
        return np.asarray(self._qp.results.x)


def candidates(problem: AllocationProblem) -> list[tuple[str, Callable[[], Any]]]:
    """Every candidate that can be built here, as ``(name, factory)``."""
    out: list[tuple[str, Callable[[], Any]]] = [
        ("daqp (shipped, warm)", lambda: DaqpAllocator(problem)),
        ("daqp (cold)", lambda: DaqpCold(problem)),
        ("bvls (shipped, reference)", lambda: BvlsAllocator(problem)),
    ]
    try:
        import osqp  # noqa: F401

        out.append(("osqp (default tol, warm)", lambda: Osqp(problem)))
        out.append(("osqp (eps 1e-8, polish, warm)", lambda: Osqp(problem, eps=1e-8)))
    except ImportError:
        pass
    try:
        import proxsuite  # noqa: F401

        out.append(("proxsuite (dense, default tol, warm)", lambda: Proxsuite(problem)))
        out.append(("proxsuite (dense, eps 1e-9, warm)", lambda: Proxsuite(problem, 1e-9)))
    except ImportError:
        pass
    return out


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """Run the benchmark, print a Markdown table, return one row per candidate."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--balls", type=int, default=8)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=3, help="passes over the sequence (median)")
    args = ap.parse_args(argv)

    problem, _, seq = instances(args.balls, args.steps, args.seed)
    ref = BvlsAllocator(problem)
    ref_v = [ref.solve(g, u) for g, u in seq]
    ref_obj = np.array([problem.objective(g, u, v) for (g, u), v in zip(seq, ref_v, strict=True)])
    rtol = 0.02
    saturated = sum(
        bool(
            np.any(
                np.linalg.norm(np.einsum("mad,a->md", g, v) - u, axis=1)
                > rtol * np.linalg.norm(u, axis=1) + 1e-4
            )
        )
        for (g, u), v in zip(seq, ref_v, strict=True)
    )
    rows = []
    for name, make in candidates(problem):
        times: list[float] = []
        viol = gap = kkt = 0.0
        for _ in range(args.repeat):
            solver = make()
            for k, (g, u) in enumerate(seq):
                t0 = time.perf_counter()
                v = solver.solve(g, u)
                times.append(time.perf_counter() - t0)
                viol = max(
                    viol,
                    float(np.max(np.maximum(problem.lower - v, 0.0))),
                    float(np.max(np.maximum(v - problem.upper, 0.0))),
                )
                vc = np.clip(v, problem.lower, problem.upper)
                obj = problem.objective(g, u, vc)
                gap = max(gap, (obj - ref_obj[k]) / max(ref_obj[k], 1e-12))
                kkt = max(kkt, problem.kkt_residual(g, u, vc))
        t = np.array(times) * 1e3
        rows.append(
            {
                "solver": name,
                "median_ms": float(np.median(t)),
                "p90_ms": float(np.percentile(t, 90)),
                "max_ms": float(t.max()),
                "bound_violation": viol,
                "objective_gap": gap,
                "kkt_residual": kkt,
            }
        )
    print(
        f"allocation of {args.balls} balls on {problem.n_actuators} coils, "
        f"{args.steps} consecutive steps x {args.repeat}, {saturated} steps saturated "
        f"(BVLS reference), lambda = {problem.regularization:g}, "
        f"force scale {1e3 * problem.force_scale:.1f} mN\n"
    )
    print(
        "| solver | median ms | p90 ms | max ms | bound violation | objective gap (rel.) "
        "| KKT residual (clipped) |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(
            f"| {r['solver']} | {r['median_ms']:.3f} | {r['p90_ms']:.3f} | {r['max_ms']:.2f} "
            f"| {r['bound_violation']:.1e} | {r['objective_gap']:.1e} "
            f"| {r['kkt_residual']:.1e} |"
        )
    return rows


if __name__ == "__main__":
    main(sys.argv[1:])
    sys.exit(0)
