"""The simulated platform: integration, dissipation, contacts, walls, camera."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fieldplan.model import build_model
from fieldplan.notation import interleave
from fieldplan.tracking.platform import Platform, SimulatedPlatform
from fieldplan.tracking.problems import demo_scenario
from fieldplan.tracking.settings import Mismatch, PlantSettings

TS = 0.01


def _platform(kind: str = "single", state: np.ndarray | None = None, **kw) -> SimulatedPlatform:
    seed = kw.pop("seed", 0)
    return SimulatedPlatform(
        demo_scenario(kind), TS, PlantSettings(**kw), seed=seed, initial_state=state
    )


def test_is_a_platform() -> None:
    assert isinstance(_platform(), Platform)


def test_field_motion_matches_an_accurate_ode_solution() -> None:
    sc = demo_scenario("single")
    model = build_model(sc)
    x0 = np.array([[0.03, 0.05, 0.09, -0.02]])
    plat = SimulatedPlatform(sc, TS, PlantSettings(), initial_state=x0)
    v = np.zeros(model.actuators.count)
    v[[9, 18, 19]] = [1.0, 0.6, 0.3]
    me = model.effective_masses()[0]

    def rhs(_t: float, s: np.ndarray) -> np.ndarray:
        f = model.field.force(0, s[[0, 2]], v)
        return np.array([s[1], f[0] / me, s[3], f[1] / me])

    sol = solve_ivp(rhs, (0, 5 * TS), x0[0], rtol=1e-12, atol=1e-14, dense_output=True)
    for k in range(1, 6):
        plat.apply(v)
        np.testing.assert_allclose(plat.state[0], sol.sol(k * TS), rtol=0, atol=1e-9)
    assert math.isclose(plat.time, 5 * TS, rel_tol=1e-12)


def test_viscous_damping_decays_exponentially_and_rolling_resistance_stops() -> None:
    x0 = np.array([[0.05, 0.1, 0.09, 0.0]])
    d = 0.03125
    plat = _platform(state=x0, mismatch=Mismatch(damping=d))
    me = plat.effective_mass[0]
    zero = np.zeros(64)
    for _ in range(20):
        plat.apply(zero)
    assert math.isclose(plat.state[0, 1], 0.1 * math.exp(-d / me * 0.2), rel_tol=1e-8)

    plat = _platform(state=x0, mismatch=Mismatch(rolling=0.01))
    decel = 0.01 * 9.81 / 1.4
    for _ in range(20):
        plat.apply(zero)
    assert math.isclose(plat.state[0, 1], 0.1 - decel * 0.2, rel_tol=1e-9)
    for _ in range(200):  # 0.1 m/s is gone after ~1.4 s; the ball stays put afterwards
        plat.apply(zero)
    assert plat.state[0, 1] == 0.0


def test_field_mismatch_scales_the_plant_field() -> None:
    sc = demo_scenario("single")
    model = build_model(sc)
    plat = SimulatedPlatform(sc, TS, PlantSettings(mismatch=Mismatch(c=0.1, b=0.05)))
    np.testing.assert_allclose(plat.field.c, 1.1 * model.field.c, rtol=1e-12, atol=0)
    np.testing.assert_allclose(plat.field.b, 1.05 * model.field.b, rtol=1e-12, atol=0)
    a = SimulatedPlatform(
        demo_scenario("four"), TS, PlantSettings(mismatch=Mismatch(c_spread=0.05)), seed=1
    )
    b = SimulatedPlatform(
        demo_scenario("four"), TS, PlantSettings(mismatch=Mismatch(c_spread=0.05)), seed=2
    )
    assert len(set(np.round(a.field.c / model.field.c[0], 12))) == 4
    assert not np.allclose(a.field.c, b.field.c, rtol=1e-3, atol=0)


@pytest.mark.parametrize("restitution", [1.0, 0.5, 0.0])
def test_head_on_collision_conserves_momentum_and_counts_one_contact(restitution: float) -> None:
    x0 = interleave(
        np.array([[0.08, 0.0875], [0.095, 0.0875]]), np.array([[0.1, 0.0], [-0.1, 0.0]])
    )
    plat = _platform("collide", state=x0, restitution=restitution)
    zero = np.zeros(64)
    for _ in range(10):
        plat.apply(zero)
    assert len(plat.contacts) == 1
    c = plat.contacts[0]
    assert c.pair == (1, 0) and math.isclose(c.speed, 0.2, rel_tol=1e-9)
    vel = plat.state[:, 1]
    assert math.isclose(vel.sum(), 0.0, abs_tol=1e-12)  # momentum (equal masses)
    assert math.isclose(vel[1] - vel[0], restitution * 0.2, rel_tol=1e-9, abs_tol=1e-12)
    assert plat.min_clearance <= 0
    # after the collision they are apart, not overlapping
    gap = abs(plat.state[1, 0] - plat.state[0, 0]) - 0.01
    assert gap >= -1e-12


def test_ball_stops_at_the_wall() -> None:
    x0 = np.array([[0.17, 0.5, 0.09, 0.01]])
    plat = _platform(state=x0)
    for _ in range(10):
        plat.apply(np.zeros(64))
    upper = plat.upper[0, 0]
    assert plat.state[0, 0] == upper and plat.state[0, 1] == 0.0
    assert plat.state[0, 3] == 0.01  # the other axis keeps moving
    assert plat.wall_hits == 1


def test_camera_noise_is_seeded_and_delay_is_whole_samples() -> None:
    x0 = np.array([[0.05, 0.2, 0.09, 0.0]])
    p1 = _platform(state=x0, noise=1e-3, seed=5)
    p2 = _platform(state=x0, noise=1e-3, seed=5)
    p3 = _platform(state=x0, noise=1e-3, seed=6)
    errs = []
    for _ in range(300):
        m1 = p1.measure()
        np.testing.assert_array_equal(m1, p2.measure())
        assert not np.array_equal(m1, p3.measure())
        errs.append(m1 - p1.positions())
        for p in (p1, p2, p3):
            p.state[:] = x0  # keep the ball in place: only the noise matters here
            p.apply(np.zeros(64))
    assert abs(np.std(errs) / 1e-3 - 1) < 0.1

    plat = _platform(state=x0, delay=2)
    truth = [plat.positions()]
    for _ in range(6):
        plat.apply(np.zeros(64))
        truth.append(plat.positions())
        np.testing.assert_array_equal(plat.measure(), truth[max(len(truth) - 3, 0)])


def test_settings_reject_bad_values() -> None:
    with pytest.raises(ValueError, match="fine_step"):
        PlantSettings(fine_step=0.002)
    with pytest.raises(ValueError, match="delay"):
        PlantSettings(delay=-1)
    with pytest.raises(ValueError, match="unknown mismatch 'friction'"):
        Mismatch.parse("c=0.1,friction=0.2")
    with pytest.raises(ValueError, match="not a number"):
        Mismatch.parse("c=ten")
    m = Mismatch.parse("b=0.02", base=Mismatch(c=0.1))
    assert (m.c, m.b) == (0.1, 0.02)
