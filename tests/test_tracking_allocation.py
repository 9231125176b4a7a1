"""The allocation contract, run against every shipped :class:`Allocator`."""

from __future__ import annotations

import numpy as np
import pytest

from fieldplan.model import build_model
from fieldplan.tracking.allocation import (
    ALLOCATORS,
    AllocationProblem,
    Allocator,
    BvlsAllocator,
    allocate,
    make_allocator,
)
from fieldplan.tracking.problems import demo_scenario

#: Attainable forces are reproduced to this relative error (lambda = 1e-6 costs ~1e-5).
FORCE_RTOL = 1e-4
#: Box-QP optimality conditions, in the scaled problem (entries of order one).
KKT_TOL = 1e-8
#: Objective against the BVLS reference, relative.
OBJECTIVE_RTOL = 1e-8


@pytest.fixture(scope="module")
def setting() -> tuple[AllocationProblem, object]:
    moves = [((0.02 + 0.0175 * k, 0.02), (0.02 + 0.0175 * k, 0.15)) for k in range(8)]
    model = build_model(demo_scenario("single", moves=moves))
    return AllocationProblem.for_model(model), model


def _instances(model: object, n: int, seed: int, scale: float) -> list[tuple]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        pos = rng.uniform(-0.005, 0.18, size=(8, 2))
        g = model.field.all_gains(pos)  # type: ignore[attr-defined]
        out.append((g, scale * rng.standard_normal((8, 2))))
    return out


@pytest.mark.parametrize("name", sorted(ALLOCATORS))
def test_allocator_contract(name: str, setting: tuple) -> None:
    problem, model = setting
    alloc = make_allocator(name, problem)
    assert isinstance(alloc, Allocator)
    assert alloc.problem is problem
    rng = np.random.default_rng(1)

    # 1. attainable forces (made by commands inside the bounds) are reproduced
    for g, _ in _instances(model, 10, 2, 1.0):
        v0 = rng.uniform(0.05, 0.95, problem.n_actuators)
        u = np.einsum("mad,a->md", g, v0)
        res = allocate(alloc, g, u)
        assert not res.saturated
        assert np.all(res.commands >= problem.lower) and np.all(res.commands <= problem.upper)
        np.testing.assert_allclose(res.achieved, u, rtol=0, atol=FORCE_RTOL * np.abs(u).max())
        assert res.seconds > 0

    # 2. any force, attainable or not: bounded, optimal (KKT), equal to the reference
    ref = BvlsAllocator(problem)
    saturated = 0
    for g, u in _instances(model, 15, 3, 0.02):
        res = allocate(alloc, g, u)
        v = res.commands
        assert v.shape == (problem.n_actuators,)
        assert np.all(v >= problem.lower) and np.all(v <= problem.upper)
        assert problem.kkt_residual(g, u, v) < KKT_TOL
        best = problem.objective(g, u, ref.solve(g, u))
        assert problem.objective(g, u, v) <= best * (1 + OBJECTIVE_RTOL) + 1e-15
        np.testing.assert_allclose(res.achieved, np.einsum("mad,a->md", g, v))
        saturated += res.saturated
    assert saturated > 0  # 20 mN in random directions is often out of reach

    # 3. far out of reach: the best bounded commands, flagged as saturated
    g, u = _instances(model, 1, 4, 1.0)[0]
    res = allocate(alloc, g, u)
    assert res.saturated
    assert np.all(res.commands >= problem.lower) and np.all(res.commands <= problem.upper)
    assert problem.kkt_residual(g, u, res.commands) < KKT_TOL


@pytest.mark.parametrize("name", sorted(ALLOCATORS))
def test_allocator_sequence_equals_fresh_solves(name: str, setting: tuple) -> None:
    """Warm starts change the path to the answer, not the answer."""
    problem, model = setting
    warm = make_allocator(name, problem)
    base = model.field.all_gains(np.full((8, 2), 0.08) + np.arange(16).reshape(8, 2) * 0.004)
    for k in range(20):
        pos = 0.08 + np.arange(16).reshape(8, 2) * 0.004 + 0.002 * np.sin(0.3 * k)
        g = model.field.all_gains(pos) if k else base
        u = 0.006 * np.stack([np.cos(0.2 * k + np.arange(8)), np.sin(0.2 * k + np.arange(8))], 1)
        v_warm = warm.solve(g, u)
        v_cold = make_allocator(name, problem).solve(g, u)
        assert abs(problem.objective(g, u, v_warm) - problem.objective(g, u, v_cold)) <= (
            1e-9 * problem.objective(g, u, v_cold) + 1e-15
        )


def test_unknown_allocator_is_rejected(setting: tuple) -> None:
    with pytest.raises(ValueError, match="known: "):
        make_allocator("cplex", setting[0])


def test_force_scale_is_one_coils_peak_force(setting: tuple) -> None:
    problem, model = setting
    # the field of one coil at full command, sampled along a line through its axis
    coil = model.actuators.positions[27]
    xs = np.linspace(0.0, 0.05, 5001)
    pos = coil[None, :] + np.stack([xs, np.zeros_like(xs)], 1)
    v = np.zeros(model.actuators.count)
    v[27] = 1.0
    peak = max(np.linalg.norm(model.field.force(0, p, v)) for p in pos)
    assert abs(peak / problem.force_scale - 1) < 1e-6


class _FailingModel:
    """Stands in for ``daqp.Model``: reports cycling (exit flag -2) on every solve."""

    settings: dict = {}

    def setup(self, *args: object) -> tuple[int, float]:
        return 1, 0.0

    def update(self, **kw: object) -> int:
        return 0

    def solve(self) -> tuple[np.ndarray, float, int, dict]:
        return np.full(64, np.nan), 0.0, -2, {"iterations": 0}


def test_daqp_failure_is_retried_then_falls_back_to_the_reference(setting, monkeypatch) -> None:
    from fieldplan.tracking.allocation import DaqpAllocator

    problem, model = setting
    g, u = _instances(model, 1, 5, 0.005)[0]
    alloc = DaqpAllocator(problem)
    monkeypatch.setattr(alloc._daqp, "Model", _FailingModel)
    v = alloc.solve(g, u)
    assert alloc.retries == 1 and alloc.fallbacks == 1
    np.testing.assert_allclose(v, BvlsAllocator(problem).solve(g, u))
