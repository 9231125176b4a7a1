"""Velocity filter (paper eq. 27), disturbance observer and LQR gain (eq. 29)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from fieldplan.model import PointMass
from fieldplan.tracking.estimator import DisturbanceObserver, VelocityFilter
from fieldplan.tracking.lqr import dlqr, double_integrator, riccati_residual, tracking_gain

TS = 0.01


@pytest.mark.parametrize("filter_time", [0.01, 0.03, 0.05])
def test_filter_step_response_matches_transfer_function(filter_time: float) -> None:
    f = VelocityFilter(filter_time, TS, positions=np.zeros((1, 1)))
    n = 40
    out = np.array([f.update(np.ones((1, 1)))[0, 0] for _ in range(n)])
    num, den = f.transfer_function()
    _, (ref,) = scipy.signal.dlti(num, den, dt=TS).step(n=n)
    np.testing.assert_allclose(out, ref[:, 0], rtol=1e-12, atol=1e-12)
    # a unit step of position is an impulse of area 1 in velocity
    assert math.isclose(out.sum() * TS, 1.0, rel_tol=1e-3 if filter_time > TS else 1e-12)


def test_filter_recovers_a_constant_velocity_and_rejects_unstable_constants() -> None:
    v = np.array([[0.2, -0.1], [0.0, 0.05]])
    f = VelocityFilter(0.05, TS, positions=np.zeros((2, 2)))
    for k in range(1, 200):
        est = f.update(v * k * TS)
    np.testing.assert_allclose(est, v, rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError, match="Ts / 2"):
        VelocityFilter(TS / 2, TS, positions=np.zeros((1, 2)))


def test_filter_noise_follows_the_stated_formula() -> None:
    t, sigma = 0.05, 2e-4
    rng = np.random.default_rng(3)
    f = VelocityFilter(t, TS, positions=np.zeros((1, 1)))
    out = np.array([f.update(sigma * rng.standard_normal((1, 1)))[0, 0] for _ in range(40000)])
    expected = sigma * math.sqrt(2.0 / (t * (2 * t - TS)))
    assert abs(out[100:].std() / expected - 1.0) < 0.03


def test_scalar_lqr_by_hand() -> None:
    # x+ = x + u, Q = R = 1: P = 1 + P - P^2 / (1 + P) -> P^2 - P - 1 = 0
    k, p = dlqr(np.eye(1), np.eye(1), np.eye(1), np.eye(1))
    golden = (1 + math.sqrt(5)) / 2
    assert math.isclose(p[0, 0], golden, rel_tol=1e-12)
    assert math.isclose(k[0, 0], golden / (1 + golden), rel_tol=1e-12)


def _cost(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray, k: np.ndarray) -> float:
    """Infinite-horizon cost trace(P_K) of the policy u = -K x (Lyapunov equation)."""
    acl = a - b @ k
    p = scipy.linalg.solve_discrete_lyapunov(acl.T, q + k.T @ r @ k)
    return float(np.trace(p))


@pytest.mark.parametrize("mass", [1.0, 1.4 * 0.00419])
def test_double_integrator_lqr_is_optimal_and_stabilizing(mass: float) -> None:
    a, b = double_integrator(TS, dim=2, mass=mass)
    q, r = np.diag([2.0, 3.0, 2.0, 3.0]), np.diag([2.0, 2.0])
    k, p = dlqr(a, b, q, r)
    assert riccati_residual(a, b, q, r, p) < 1e-8 * np.abs(p).max()
    assert np.abs(np.linalg.eigvals(a - b @ k)).max() < 1.0
    # decoupled axes: x error never drives the y force
    tiny = 1e-10 * np.abs(k).max()
    assert np.abs(k[0, 2:]).max() < tiny and np.abs(k[1, :2]).max() < tiny
    best = _cost(a, b, q, r, k)
    rng = np.random.default_rng(0)
    for _ in range(10):
        dk = 1e-2 * rng.standard_normal(k.shape) * np.abs(k).max()
        acl = a - b @ (k + dk)
        if np.abs(np.linalg.eigvals(acl)).max() < 1.0:
            assert _cost(a, b, q, r, k + dk) >= best * (1 - 1e-12)


def test_tracking_gain_units() -> None:
    me = 1.4 * 0.00419
    acc = tracking_gain(TS, 2, lqr_input="acceleration", effective_mass=me)
    # acceleration design: the force gain is the effective mass times a mass-free gain
    np.testing.assert_allclose(acc, me * tracking_gain(TS, 2, lqr_input="acceleration"))
    force = tracking_gain(TS, 2, lqr_input="force", effective_mass=me)
    a, b = double_integrator(TS, 2, mass=me)
    assert np.abs(np.linalg.eigvals(a - b @ force)).max() < 1.0
    # the force design is much stiffer in velocity than the per-unit-mass one
    assert force[0, 1] > 20 * acc[0, 1]
    with pytest.raises(ValueError):
        tracking_gain(TS, 2, lqr_input="torque")


@pytest.mark.parametrize("noise", [0.0, 2e-4])
def test_disturbance_observer_finds_an_unmodelled_force(noise: float) -> None:
    """A 10 mm ball pushed by a known force plus a constant unknown one, seen by a noisy
    camera: the observer's estimate converges to the unknown force (3 mN on x, -2 mN on y),
    and stays near zero on a second ball that has none."""
    me = 7 / 5 * 0.00419
    body = PointMass(effective_mass=me, dim=2)
    obs = DisturbanceObserver([body, body], TS, np.zeros((2, 2)), noise=2e-4, rate=0.02)
    unknown = np.array([[3e-3, -2e-3], [0.0, 0.0]])
    rng = np.random.default_rng(0)
    p = np.zeros((2, 2))
    v = np.zeros((2, 2))
    est = []
    for n in range(300):
        known = 2e-3 * np.sin(2 * np.pi * n * TS) * np.ones((2, 2))
        est.append(obs.correct(p + noise * rng.standard_normal(p.shape)))
        obs.predict(known)
        a = (known + unknown) / me
        p = p + TS * v + 0.5 * TS * TS * a
        v = v + TS * a
    tail = np.mean(est[-50:], axis=0)
    np.testing.assert_allclose(tail, unknown, atol=3e-4)
