"""The NLP of eq. (14): collision and goal constraints, bounds, and packing."""

from __future__ import annotations

import numpy as np
import pytest

from fieldplan import problems
from fieldplan.model import build_model
from fieldplan.notation import interleave
from fieldplan.solvers import build_transcription


def _rows(tr, group):
    return np.array([i for i, lab in enumerate(tr.labels) if lab[0] == group])


@pytest.mark.parametrize("method", ["baseline", "fast"])
def test_collision_rows_are_negative_exactly_when_balls_overlap(method):
    s = problems.swap_line(2, grid=(4, 4), horizon=0.2, sample_time=0.02)
    tr = build_transcription(s, build_model(s), method)
    n = tr.n_knots
    need = 2 * 0.005 + s.plan.safety_margin
    pos = np.zeros((n, 2, 2))
    pos[:, 0] = [0.02, 0.03]
    # ball 1 at a distance that shrinks through the required one
    dist = np.linspace(2 * need, 0.5 * need, n)
    pos[:, 1, 0] = 0.02 + dist
    pos[:, 1, 1] = 0.03
    z = tr.pack(interleave(pos, np.zeros_like(pos)), np.zeros((n - 1, tr.dims[3])))
    g = tr.g_function(z)
    rows = _rows(tr, "collision")
    knots = np.array([tr.labels[i][1] for i in rows])
    vals = g[rows]
    for k, val in zip(knots, vals, strict=True):
        assert (val >= 0) == (dist[k] >= need - 1e-12), (k, dist[k], val)


@pytest.mark.parametrize("method", ["baseline", "fast"])
def test_goal_disc_constraint(method, tmp_path):
    s = problems.single_ball(horizon=0.2, sample_time=0.02)
    doc = s.to_dict()
    doc["objects"][0]["goal_tolerance"] = 0.01
    from fieldplan.scenario import scenario_from_dict

    s = scenario_from_dict(doc)
    tr = build_transcription(s, build_model(s), method)
    rows = _rows(tr, "goal")
    assert len(rows) == 1
    n = tr.n_knots
    goal = np.array(s.objects[0].goal)
    for off, inside in [(0.005, True), (0.0099, True), (0.0101, False), (0.02, False)]:
        pos = np.linspace(s.starts()[0], goal - [off, 0.0], n)[:, None, :]
        z = tr.pack(interleave(pos, np.zeros_like(pos)), np.zeros((n - 1, tr.dims[3])))
        g = tr.g_function(z)[rows[0]]
        assert (tr.lbg[rows[0]] <= g <= tr.ubg[rows[0]]) == inside


def test_point_goal_start_and_workspace_are_variable_bounds():
    s = problems.single_ball(horizon=0.2, sample_time=0.02)
    tr = build_transcription(s, build_model(s), "baseline")
    n = tr.n_knots
    lo = tr.unpack(np.where(np.isfinite(tr.lbx), tr.lbx, 0.0))["states"]
    hi = tr.unpack(np.where(np.isfinite(tr.ubx), tr.ubx, 0.0))["states"]
    np.testing.assert_allclose(lo[0, 0, 0::2], s.objects[0].start)
    np.testing.assert_allclose(hi[-1, 0, 0::2], s.objects[0].goal)
    np.testing.assert_allclose(lo[n // 2, 0, 0::2], np.array(s.platform.workspace_lower) + 0.005)
    np.testing.assert_allclose(hi[n // 2, 0, 0::2], np.array(s.platform.workspace_upper) - 0.005)


def test_pack_unpack_round_trip():
    s = problems.swap_line(2, grid=(4, 4), horizon=0.2, sample_time=0.02)
    tr = build_transcription(s, build_model(s), "baseline")
    n, m, d, a = tr.dims
    rng = np.random.default_rng(0)
    states = rng.normal(size=(n, m, 2 * d)) * 0.01
    commands = rng.uniform(size=(n - 1, a))
    out = tr.unpack(tr.pack(states, commands))
    np.testing.assert_allclose(out["states"], states, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(out["commands"], commands)
