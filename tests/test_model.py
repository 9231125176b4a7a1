"""The platform model: monopole field (eqs. 18-21), body dynamics (eqs. 15-16), RK4 (eq. 12)."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from fieldplan.model import ActuatorArray, ForceField, MonopoleField, PointMass, discrete_step

C, B = 2.07525e-10, 0.0166


def _field(m: int = 2) -> MonopoleField:
    return MonopoleField(ActuatorArray.grid(3, 2, 0.025), c=np.full(m, C), b=np.full(m, B))


def test_grid_positions_and_order():
    a = ActuatorArray.grid(3, 2, 0.025, origin=(0.1, -0.2))
    assert a.count == 6
    # actuator (i, j) at origin + (i, j) * pitch, index i * ny + j
    np.testing.assert_allclose(a.positions[1 * 2 + 1], [0.125, -0.175])
    np.testing.assert_allclose(a.positions[2 * 2 + 0], [0.15, -0.2])


def test_force_against_hand_computed_value():
    f = _field()
    p = np.array([0.01, 0.02])
    v = np.zeros(6)
    v[0] = 1.0  # coil (0, 0) at the origin only
    # G = c (X - p) / (|p - X|^2 + b^2)^3, attractive: points from the ball to the coil
    den = (0.01**2 + 0.02**2 + B**2) ** 3
    expected = C * np.array([-0.01, -0.02]) / den
    np.testing.assert_allclose(f.force(0, p, v), expected, rtol=1e-12)
    assert np.all(np.sign(f.force(0, p, v)) == [-1, -1])


def test_force_is_linear_in_command_and_peaks_at_b_over_sqrt5():
    f = MonopoleField(ActuatorArray.grid(1, 1, 0.025), c=np.array([C]), b=np.array([B]))
    v1, v2 = np.array([0.3]), np.array([0.5])
    p = np.array([0.004, 0.0])
    np.testing.assert_allclose(f.force(0, p, v1 + v2), f.force(0, p, v1) + f.force(0, p, v2))
    d = np.linspace(1e-4, 0.05, 20001)
    mag = [abs(f.force(0, np.array([x, 0.0]), np.array([1.0]))[0]) for x in d]
    assert d[int(np.argmax(mag))] == pytest.approx(B / math.sqrt(5), rel=1e-3)


def test_numeric_and_symbolic_agree_and_derivatives_match_finite_differences():
    f = _field()
    assert isinstance(f, ForceField)
    rng = np.random.default_rng(1)
    p = ca.SX.sym("p", 2)
    v = ca.SX.sym("v", 6)
    expr = f.force_sym(1, p, v)
    fun = ca.Function("F", [p, v], [expr])
    jac = ca.Function("J", [p, v], [ca.jacobian(expr, ca.vertcat(p, v))])
    for _ in range(5):
        p0 = rng.uniform(-0.01, 0.06, 2)
        v0 = rng.uniform(0, 1, 6)
        np.testing.assert_allclose(
            np.asarray(fun(p0, v0)).ravel(), f.force(1, p0, v0), rtol=1e-12, atol=1e-18
        )
        # central finite differences of the numeric field
        z0 = np.concatenate([p0, v0])
        fd = np.empty((2, 8))
        for i in range(8):
            e = np.zeros(8)
            e[i] = 1e-7 if i < 2 else 1e-4
            plus = f.force(1, (z0 + e)[:2], (z0 + e)[2:])
            minus = f.force(1, (z0 - e)[:2], (z0 - e)[2:])
            fd[:, i] = (plus - minus) / (2 * e[i])
        np.testing.assert_allclose(np.asarray(jac(p0, v0)), fd, rtol=1e-5, atol=1e-9)


def test_all_gains_matches_per_object_gains():
    f = MonopoleField(
        ActuatorArray.grid(3, 2, 0.025), c=np.array([C, 2 * C]), b=np.array([B, 0.02])
    )
    pos = np.array([[0.01, 0.02], [0.03, 0.0]])
    g = f.all_gains(pos)
    for j in range(2):
        np.testing.assert_allclose(g[j], f.gains(j, pos[j]))


def test_rolling_ball_effective_mass(single_ball):
    o = single_ball.objects[0]
    assert o.effective_mass == pytest.approx(1.4 * o.mass)


@pytest.mark.parametrize("dim", [2, 3])
def test_rk4_matches_closed_form_of_double_integrator(dim):
    body = PointMass(effective_mass=0.005, dim=dim)
    rng = np.random.default_rng(0)
    x = rng.normal(size=2 * dim)
    u = rng.normal(size=dim) * 0.01
    h = 0.01
    nxt = discrete_step(lambda s: body.derivative(s, u), x, h, "rk4")
    a = u / 0.005
    np.testing.assert_allclose(nxt[0::2], x[0::2] + h * x[1::2] + 0.5 * h * h * a, rtol=1e-12)
    np.testing.assert_allclose(nxt[1::2], x[1::2] + h * a, rtol=1e-12)
    euler = discrete_step(lambda s: body.derivative(s, u), x, h, "euler")
    np.testing.assert_allclose(euler[0::2], x[0::2] + h * x[1::2])
    assert not np.allclose(euler[0::2], nxt[0::2], rtol=1e-12, atol=0)


def test_rk4_is_fourth_order_under_a_position_dependent_force():
    f = MonopoleField(ActuatorArray.grid(1, 1, 0.025), c=np.array([C]), b=np.array([B]))
    body = PointMass(0.00419 * 1.4)
    v = np.array([1.0])
    x0 = np.array([0.01, 0.0, 0.004, 0.0])

    def run(steps: int) -> np.ndarray:
        x = x0.copy()
        for _ in range(steps):
            x = discrete_step(
                lambda s: body.derivative(s, f.force(0, s[0::2], v)), x, 0.02 / steps, "rk4"
            )
        return x

    ref = run(256)
    e1 = np.linalg.norm(run(4) - ref)
    e2 = np.linalg.norm(run(8) - ref)
    assert 10 < e1 / e2 < 25  # 2^4 = 16
