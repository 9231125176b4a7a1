"""Tests of fieldplan.initializers.prioritized (space-time prioritized planning)."""

from __future__ import annotations

import numpy as np
import pytest

from fieldplan import problems
from fieldplan.errors import InputError
from fieldplan.initializers import LinearInitializer, get_initializer
from fieldplan.initializers import rrt as rrt_module
from fieldplan.initializers.prioritized import (
    PrioritizedInitializer,
    plan_prioritized,
    priority_order,
)
from fieldplan.initializers.rrt import RRTInitializer
from fieldplan.initializers.rrt_paths import RRTFailure
from fieldplan.model import build_model
from fieldplan.scenario import Scenario, scenario_from_dict
from fieldplan.solve import make_guess


def knot_problems(scenario: Scenario, pos: np.ndarray) -> list[str]:
    """Independent check of eq. (24) and the boxes at every knot ``(N, M, D)``."""
    r = scenario.radii()
    lo, hi = scenario.center_bounds()
    out = []
    if np.any(pos < lo[None]) or np.any(pos > hi[None]):
        out.append("a center outside its box")
    m = scenario.n_objects
    for k in range(m):
        for j in range(k + 1, m):
            dist = np.linalg.norm(pos[:, k] - pos[:, j], axis=-1)
            need = r[k] + r[j] + scenario.plan.safety_margin
            if dist.min() < need:
                out.append(f"objects {k},{j}: {dist.min():.6g} < {need:.6g}")
    return out


def corridor(width: float) -> Scenario:
    """Two balls swapping along a corridor whose centers may move ``width`` across."""
    doc = problems.swap_line(2).to_dict()
    y = doc["objects"][0]["start"][1]
    r = doc["objects"][0]["radius"]
    lo, hi = doc["platform"]["workspace"]
    doc["platform"]["workspace"] = [[lo[0], y - r - width / 2], [hi[0], y + r + width / 2]]
    return scenario_from_dict(doc, "corridor")


def test_crowded_ring_is_clear_at_the_knots_with_the_margin():
    s = problems.ring(8, sample_time=0.02)  # all eight meet in the middle
    n = s.plan.n_knots
    linear = LinearInitializer().positions(s, n, 0)
    assert knot_problems(s, linear)  # the straight lines collide: planning is needed
    pos = PrioritizedInitializer().positions(s, n, 0)
    assert pos.shape == (n, 8, 2)
    assert np.array_equal(pos[0], s.starts()) and np.array_equal(pos[-1], s.goals())
    assert knot_problems(s, pos) == []


def test_head_on_swap_where_the_linear_start_collides():
    s = problems.swap_line(2)
    n = s.plan.n_knots
    assert knot_problems(s, LinearInitializer().positions(s, n, 0))
    pos = get_initializer("prioritized").positions(s, n, 0)
    assert knot_problems(s, pos) == []
    assert np.array_equal(pos[0], s.starts()) and np.array_equal(pos[-1], s.goals())


def test_space_time_paths_are_monotone_clear_and_within_the_speed_bound():
    s = problems.rearrange8()
    plan = plan_prioritized(s, seed=3, speed_factor=3.0)
    assert np.all(np.diff(plan.times) > 0) and plan.times[0] == 0 and plan.times[-1] == 1
    assert np.array_equal(plan.positions[0], s.starts())
    assert np.array_equal(plan.positions[-1], s.goals())
    # every vertex (the paths are affine in t between them) is clear
    assert knot_problems(s, plan.positions) == []
    # and densely between the vertices
    lam = np.linspace(0.0, 1.0, 9)[:, None, None, None]
    dense = plan.positions[:-1][None] + lam * np.diff(plan.positions, axis=0)[None]
    assert knot_problems(s, dense.reshape(-1, 8, 2)) == []
    step = np.linalg.norm(np.diff(plan.positions, axis=0), axis=-1)
    longest = np.max(np.linalg.norm(s.goals() - s.starts(), axis=-1))
    assert np.all(step <= 3.0 * longest * np.diff(plan.times)[:, None] * (1 + 1e-9))
    assert sorted(plan.order) == list(range(8))


def test_order_is_longest_first():
    starts = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    goals = np.array([[0.01, 0.0], [0.05, 0.0], [0.01, 0.0]])
    assert priority_order(starts, goals) == [1, 0, 2]


def test_same_seed_same_guess():
    s = problems.swap_line(3)
    a = PrioritizedInitializer().positions(s, s.plan.n_knots, 5)
    b = PrioritizedInitializer().positions(s, s.plan.n_knots, 5)
    assert np.array_equal(a, b)


@pytest.mark.parametrize(
    ("option", "value"),
    [("time_limit", 0.0), ("speed_factor", 0.5), ("restarts", -1), ("order", [0, 0]),
     ("order", [0, 1, 2])],
)
def test_bad_options_are_input_errors(option, value):
    with pytest.raises(InputError, match=option):
        plan_prioritized(problems.swap_line(2), **{option: value})


def test_scenario_accepts_prioritized_and_names_it_when_wrong():
    doc = problems.swap_line(2).to_dict()
    doc["plan"]["init"] = "prioritized"
    assert scenario_from_dict(doc, "x.toml").plan.init == "prioritized"
    doc["plan"]["init"] = "priority"
    with pytest.raises(InputError, match=r"plan\.init.*prioritized"):
        scenario_from_dict(doc, "x.toml")


def test_no_path_raises_the_rrt_error():
    s = corridor(0.001)  # too narrow to pass each other
    with pytest.raises(RRTFailure, match="prioritized planning found no collision-free path"):
        plan_prioritized(s, time_limit=0.1, restarts=1)
    assert issubclass(RRTFailure, RuntimeError)


def _joint_fails(*args, **kwargs):
    raise RRTFailure("RRTConnect found no exact collision-free path (test)")


def test_rrt_falls_back_to_prioritized_and_says_so(monkeypatch):
    monkeypatch.setattr(rrt_module, "plan_joint_path", _joint_fails)
    s = problems.swap_line(2).with_plan(init="rrt")
    guess = make_guess(s, build_model(s))
    assert guess.init == "prioritized: the joint rrt found no path"
    pos = guess.states[:, :, 0::2]
    assert knot_problems(s, pos) == []
    with pytest.raises(RRTFailure, match="no exact"):
        RRTInitializer(fallback=False).positions(s, s.plan.n_knots, 0)


def test_rrt_fallback_failing_too_raises_both(monkeypatch):
    monkeypatch.setattr(rrt_module, "plan_joint_path", _joint_fails)
    with pytest.raises(RRTFailure, match="no exact.*prioritized fall-back failed too"):
        RRTInitializer(fallback_time_limit=0.05).positions(corridor(0.001), 21, 0)


def test_rrt_plans_prioritized_above_its_joint_limit_when_asked(monkeypatch):
    monkeypatch.setattr(rrt_module, "plan_joint_path", _joint_fails)  # must not be called
    s = problems.swap_line(3)
    ini = RRTInitializer(joint_max_objects=2, many="prioritized")
    pos = ini.positions(s, s.plan.n_knots, 0)
    assert ini.label == "prioritized: more than 2 objects for the joint rrt"
    assert knot_problems(s, pos) == []


def test_rrt_starts_from_straight_lines_above_its_joint_limit(monkeypatch):
    monkeypatch.setattr(rrt_module, "plan_joint_path", _joint_fails)  # must not be called
    monkeypatch.setattr(rrt_module, "JOINT_MAX_OBJECTS", 2)  # the default, read per instance
    s = problems.swap_line(3)
    ini = RRTInitializer()
    pos = ini.positions(s, s.plan.n_knots, 0)
    assert ini.label == "linear: more than 2 objects for the joint rrt"
    lines = LinearInitializer().positions(s, s.plan.n_knots, 0)
    assert np.array_equal(pos, lines)
    assert knot_problems(s, pos)  # straight lines through each other: the solver bends them
    with pytest.raises(ValueError, match="many must be"):
        RRTInitializer(many="joint")
