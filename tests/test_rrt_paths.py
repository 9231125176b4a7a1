"""Tests of fieldplan.initializers.rrt_paths (OMPL joint-space paths) and of their sampling
(fieldplan.initializers.splines)."""

from __future__ import annotations

import functools
import logging
import time

import numpy as np
import pytest

from fieldplan.initializers import splines
from fieldplan.initializers.rrt_paths import JointPath, RRTFailure, plan_joint_path
from fieldplan.initializers.splines import sample_path

RADIUS = 0.005
MARGIN = 0.002
SIDE = 0.175
LOWER_2D = np.array([-0.0075, -0.0075])
UPPER_2D = np.array([0.1825, 0.1825])


def swap_scenario(m: int) -> tuple[np.ndarray, np.ndarray]:
    """``m`` balls on the border of ``[0, SIDE]^2``, each swapping with its opposite."""
    vertical = [(0.025, 0.0), (0.025, SIDE), (0.15, 0.0), (0.15, SIDE)]
    horizontal = [(0.0, 0.025), (SIDE, 0.025), (0.0, 0.15), (SIDE, 0.15)]
    if m == 2:
        starts = vertical[:2]
    elif m == 4:
        starts = vertical[:2] + horizontal[:2]
    elif m == 8:
        starts = vertical + horizontal
    else:
        raise ValueError(m)
    starts = np.array(starts, dtype=float)
    goals = starts.copy()
    on_bottom_or_top = np.isin(starts[:, 1], (0.0, SIDE))
    goals[on_bottom_or_top, 1] = SIDE - starts[on_bottom_or_top, 1]
    goals[~on_bottom_or_top, 0] = SIDE - starts[~on_bottom_or_top, 0]
    return starts, goals


def bounds(m: int, lower: np.ndarray = LOWER_2D, upper: np.ndarray = UPPER_2D):
    return np.tile(lower, (m, 1)), np.tile(upper, (m, 1))


def violations(
    positions: np.ndarray,
    radii: np.ndarray,
    margin: float,
    lower: np.ndarray,
    upper: np.ndarray,
    per_segment: int = 0,
    atol: float = 0.0,
) -> list[str]:
    """Independent check of ``(K, M, D)`` positions, optionally densely along the chords."""
    pts = [positions]
    for t in np.linspace(0.0, 1.0, per_segment + 2)[1:-1]:
        pts.append(positions[:-1] + t * (positions[1:] - positions[:-1]))
    pts = np.concatenate(pts)
    problems = []
    if np.any(pts < lower - atol) or np.any(pts > upper + atol):
        problems.append("outside the box")
    m = positions.shape[1]
    for k in range(m):
        for ll in range(k + 1, m):
            dist = np.linalg.norm(pts[:, k] - pts[:, ll], axis=-1)
            need = radii[k] + radii[ll] + margin
            if np.any(dist < need - atol):
                problems.append(f"objects {k},{ll}: min distance {dist.min():.6g} < {need:.6g}")
    return problems


@functools.cache
def planned(m: int, seed: int = 0) -> tuple[JointPath, float]:
    starts, goals = swap_scenario(m)
    lo, hi = bounds(m)
    t0 = time.perf_counter()
    path = plan_joint_path(starts, goals, np.full(m, RADIUS), MARGIN, lo, hi, seed=seed)
    return path, time.perf_counter() - t0


def test_swap_scenarios_need_planning():
    """Sanity check of the fixtures: straight lines collide, so the planner has work to do."""
    for m in (2, 4, 8):
        starts, goals = swap_scenario(m)
        lo, hi = bounds(m)
        assert not violations(np.stack([starts, goals]), np.full(m, RADIUS), MARGIN, lo, hi)
        straight = np.stack([starts, goals])
        assert violations(straight, np.full(m, RADIUS), MARGIN, lo, hi, per_segment=64)


@pytest.mark.parametrize("m", [2, 4, 8])
def test_joint_path_is_collision_free(m):
    path, elapsed = planned(m)
    starts, goals = swap_scenario(m)
    lo, hi = bounds(m)
    w = path.waypoints
    assert w.ndim == 3 and w.shape[1:] == (m, 2) and len(w) >= 3
    assert np.array_equal(w[0], starts) and np.array_equal(w[-1], goals)
    assert path.planner == "RRTConnect" and path.simplified
    assert 0.0 < path.planning_time <= elapsed
    # exactly at the waypoints, densely (64 points per segment) in between
    assert violations(w, np.full(m, RADIUS), MARGIN, lo, hi) == []
    assert violations(w, np.full(m, RADIUS), MARGIN, lo, hi, per_segment=64, atol=1e-12) == []
    assert elapsed < 5.0


@pytest.mark.parametrize("m", [2, 4, 8])
def test_sampled_path_is_collision_free(m):
    path, _ = planned(m)
    starts, goals = swap_scenario(m)
    lo, hi = bounds(m)
    x = sample_path(path, 41)
    assert x.shape == (41, m, 2)
    assert np.array_equal(x[0], starts) and np.array_equal(x[-1], goals)
    assert violations(x, np.full(m, RADIUS), MARGIN, lo, hi) == []
    # every object progresses from its start to its goal, synchronized by one parameter
    progress = np.linalg.norm(x - starts, axis=-1) / np.linalg.norm(goals - starts, axis=-1)
    assert progress[0].max() == 0.0 and np.allclose(progress[-1], 1.0)


def test_sample_path_end_points_only():
    path, _ = planned(4)
    x = sample_path(path, 2)
    assert np.array_equal(x, path.waypoints[[0, -1]])


def test_heavy_smoothing_is_reduced_until_collision_free(caplog):
    path, _ = planned(8)
    lo, hi = bounds(8)
    with caplog.at_level(logging.DEBUG, logger=splines.__name__):
        x = sample_path(path, 60, smoothing=0.05)  # 5 cm RMS: far too much
    assert violations(x, np.full(8, RADIUS), MARGIN, lo, hi) == []
    assert np.array_equal(x[0], path.waypoints[0]) and np.array_equal(x[-1], path.waypoints[-1])
    assert any("violates" in r.getMessage() for r in caplog.records)


def test_falls_back_to_piecewise_linear(monkeypatch, caplog):
    """If every spline collides, the knots lie on the planned (collision-free) polyline."""
    path, _ = planned(2)
    w = path.waypoints
    lo, hi = bounds(2)

    def colliding_spline(waypoints, u, s, sigma):
        # straight from start to goal: the two balls meet head-on in the middle
        return (1 - s)[:, None, None] * waypoints[0] + s[:, None, None] * waypoints[-1]

    monkeypatch.setattr(splines, "_smoothed", colliding_spline)
    with caplog.at_level(logging.DEBUG, logger=splines.__name__):
        x = sample_path(path, 25)
    assert any("piecewise-linear" in r.getMessage() for r in caplog.records)
    assert violations(x, np.full(2, RADIUS), MARGIN, lo, hi, atol=1e-12) == []
    seg = np.linalg.norm((w[1:] - w[:-1]).reshape(len(w) - 1, -1), axis=1)
    u = np.concatenate([[0.0], np.cumsum(seg)]) / seg.sum()
    flat = w.reshape(len(w), -1)
    expected = np.stack([np.interp(np.linspace(0, 1, 25), u, c) for c in flat.T], axis=1)
    np.testing.assert_allclose(x.reshape(25, -1), expected, atol=1e-12)


def test_same_seed_gives_identical_paths():
    starts, goals = swap_scenario(4)
    lo, hi = bounds(4)
    args = (starts, goals, np.full(4, RADIUS), MARGIN, lo, hi)
    first = plan_joint_path(*args, seed=11)
    other = plan_joint_path(*args, seed=12)  # consumes OMPL random numbers in between
    again = plan_joint_path(*args, seed=11)
    assert np.array_equal(first.waypoints, again.waypoints)
    assert np.array_equal(sample_path(first, 30), sample_path(again, 30))
    assert not (
        first.waypoints.shape == other.waypoints.shape
        and np.array_equal(first.waypoints, other.waypoints)
    )


def test_rrt_planner_and_obstacle_predicate():
    starts, goals = swap_scenario(2)
    lo, hi = bounds(2)
    # ball 0 must stay outside this disc, which blocks its straight path (x = 0.025)
    center, keep_out = np.array([0.04, 0.0875]), 0.03

    def outside_disc(p):
        return bool(np.linalg.norm(p[0] - center) >= keep_out)

    path = plan_joint_path(
        starts,
        goals,
        np.full(2, RADIUS),
        MARGIN,
        lo,
        hi,
        seed=3,
        planner="rrt",
        obstacles=[outside_disc],
    )
    assert path.planner == "RRT"
    w = path.waypoints
    assert violations(w, np.full(2, RADIUS), MARGIN, lo, hi, per_segment=64, atol=1e-12) == []
    # a black-box predicate is only checked at a resolution (a quarter of the smallest
    # required distance, 4x finer in the final check), so a chord may graze the disc by
    # about (0.75 mm)^2 / (8 * 30 mm) = 2e-6 m between check points
    dense = np.concatenate([w[:-1] + t * (w[1:] - w[:-1]) for t in np.linspace(0, 1, 65)])
    assert np.all(np.linalg.norm(dense[:, 0] - center, axis=-1) >= keep_out - 1e-5)
    assert all(outside_disc(p) for p in w)
    x = sample_path(path, 30)
    assert np.all(np.linalg.norm(x[:, 0] - center, axis=-1) >= keep_out - 1e-5)
    assert violations(x, np.full(2, RADIUS), MARGIN, lo, hi) == []


def test_3d_cube_corners_swap():
    corners = np.array(
        [[0, 0, 0], [1, 1, 1], [1, 0, 0], [0, 1, 1], [0, 1, 0], [1, 0, 1], [0, 0, 1], [1, 1, 0]],
        dtype=float,
    )
    starts = 0.1 * corners
    goals = 0.1 - starts  # opposite corner: every straight line passes the center
    m = len(starts)
    radii = np.linspace(0.006, 0.01, m)
    lo, hi = bounds(m, np.full(3, -0.01), np.full(3, 0.11))
    assert violations(np.stack([starts, goals]), radii, MARGIN, lo, hi, per_segment=64)
    path = plan_joint_path(starts, goals, radii, MARGIN, lo, hi, seed=1)
    assert path.waypoints.shape[1:] == (m, 3)
    assert violations(path.waypoints, radii, MARGIN, lo, hi, per_segment=64, atol=1e-12) == []
    x = sample_path(path, 25)
    assert np.array_equal(x[0], starts) and np.array_equal(x[-1], goals)
    assert violations(x, radii, MARGIN, lo, hi) == []


def test_invalid_starts_name_the_objects():
    starts, goals = swap_scenario(8)
    lo, hi = bounds(8)
    bad = starts.copy()
    bad[2] = bad[0] + [0.006, 0.0]  # overlaps object 0
    bad[5] = [-0.02, 0.15]  # outside its box
    with pytest.raises(RRTFailure) as err:
        plan_joint_path(bad, goals, np.full(8, RADIUS), MARGIN, lo, hi)
    msg = str(err.value)
    assert "start" in msg and "objects 0 and 2" in msg and "object 5" in msg
    assert "object 3" not in msg and "goal" not in msg
    assert isinstance(err.value, RuntimeError)

    bad_goals = goals.copy()
    bad_goals[7] = bad_goals[6] + [0.0, 0.011]
    with pytest.raises(RRTFailure, match=r"goal configuration is invalid: objects 6 and 7"):
        plan_joint_path(starts, bad_goals, np.full(8, RADIUS), MARGIN, lo, hi)


def test_impossible_swap_times_out():
    """Two balls in a corridor too narrow to pass each other cannot swap."""
    starts = np.array([[0.0, 0.0], [0.1, 0.0]])
    lo, hi = bounds(2, np.array([0.0, 0.0]), np.array([0.1, 0.002]))
    t0 = time.perf_counter()
    with pytest.raises(RRTFailure, match="no exact collision-free path"):
        plan_joint_path(starts, starts[::-1], np.full(2, RADIUS), MARGIN, lo, hi, time_limit=0.2)
    assert time.perf_counter() - t0 < 2.0


_WORKER_SCRIPT = r"""
import os, signal, sys
import numpy as np
assert "scipy.interpolate" not in sys.modules
from fieldplan import problems
from fieldplan.initializers import spline_worker as W
from fieldplan.initializers.rrt import RRTInitializer
s = problems.swap_line(2)
assert W.usable() is None, W.usable()
assert W.start() and W.start()  # the second call finds it running
proc = W._WORKER[0][0]
os.kill(proc.pid, signal.SIGINT)  # a Ctrl-C reaches the whole group: the child ignores it
rng = np.random.default_rng(0)
w, u, t = rng.normal(size=(6, 2, 2)), np.linspace(0, 1, 6), np.linspace(0, 1, 50)
there = W.fit(w, u, t, 0.01)
assert "scipy.interpolate" not in sys.modules  # the fit ran in the child
assert np.array_equal(there, W.fit_here(w, u, t, 0.01))
W.stop()
assert not proc.is_alive() and proc.exitcode == 0, proc.exitcode
assert W.fit(w, u, t, 0.01) is None  # stopped: the caller fits itself
# the rrt initializer: its own worker, the same positions as without one
sys.modules.pop("scipy.interpolate")
a = RRTInitializer().positions(s, 21, 3)
assert not W._WORKER and "scipy.interpolate" not in sys.modules
os.environ["FIELDPLAN_THREADS"] = "1"
assert W.usable() == "one core"
b = RRTInitializer().positions(s, 21, 3)
assert "scipy.interpolate" in sys.modules and W.usable() is not None
assert np.array_equal(a, b)
print("ok")
"""


def test_spline_worker_fits_in_a_forked_child_and_ends_with_the_initializer():
    """The SciPy worker of the rrt initializer, in a fresh process (it forks only a
    process without SciPy and without other threads): its fits are this process's, bit
    for bit; it ignores Ctrl-C, ends when stopped, and the initializer's positions are the
    same with and without it."""
    import os
    import subprocess
    import sys

    if not hasattr(os, "fork"):
        pytest.skip("no fork on this system")
    env = dict(os.environ, FIELDPLAN_THREADS="2")
    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("one core: the worker is not started")
    out = subprocess.run([sys.executable, "-c", _WORKER_SCRIPT], capture_output=True,
                         text=True, env=env, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]


def test_spline_worker_is_not_started_beside_other_threads(monkeypatch):
    import threading

    from fieldplan.initializers import spline_worker

    monkeypatch.delitem(__import__("sys").modules, "scipy.interpolate", raising=False)
    monkeypatch.setattr(threading, "active_count", lambda: 2)
    assert spline_worker.usable() == "this process runs other threads"
    assert spline_worker.start() is False and not spline_worker._WORKER
