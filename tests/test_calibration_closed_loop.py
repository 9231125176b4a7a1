"""Calibration of a closed-loop run with the camera's one-sample delay: the controller's
commands answer the same camera noise the fit compares with, and with each shooting window's
state free the fit came out biased (c several per cent high); with the windows joined into one
trajectory per object (:func:`fieldplan.platform.calibration._fit_joined`) it is not."""

from __future__ import annotations

from typing import Any

import numpy as np

from fieldplan.platform.calibration import _chains, _Problem, calibrate, recorded_run
from fieldplan.scenario import scenario_from_dict
from fieldplan.tracking import ControllerSettings, Mismatch, PlantSettings, TrackSettings, track
from fieldplan.tracking.problems import demo_scenario, synthetic_plan


def _closed_loop_run(seed: int) -> tuple[Any, Any]:
    """Four balls, a 2 s plan and 0.5 s settling; plant c +5 %, b +2 %, damping 0.01 N s/m,
    rolling resistance 0.002, 0.2 mm camera noise, one sample of delay, the controller
    compensating it."""
    plan = synthetic_plan(demo_scenario("four", horizon=2.0))
    plant = PlantSettings(
        mismatch=Mismatch(c=0.05, b=0.02, c_spread=0.0, damping=0.01, rolling=0.002), noise=2e-4,
        delay=1,
    )
    s = TrackSettings(plant=plant, controller=ControllerSettings(delay_compensation=1),
                      settle=0.5)
    run = track(plan, s, seed=seed)
    return recorded_run(run.to_dict(), "run"), scenario_from_dict(plan.scenario)


def test_closed_loop_run_with_delay_recovers_c_and_b() -> None:
    """Seed 2 (the worst of seeds 0-3 for the windows apart: c +3.7 % before the rolling
    resistance was fitted, +2.6 % with it): the fit with the windows joined gives c and b
    within 1 % and 0.5 % of the truth (c within three of its stated standard deviations),
    the damping within 0.001 N s/m and the rolling resistance within 0.0005."""
    data, sc = _closed_loop_run(seed=2)
    fit = calibrate(data, sc, per_object="no")
    assert fit.joined and "windows joined" in fit.report()
    c_true, b_true = 1.05 * fit.nominal_c[0], 1.02 * fit.nominal_b[0]
    assert abs(fit.c[0] / c_true - 1) < 0.01
    assert abs(fit.b[0] / b_true - 1) < 0.005
    assert abs(fit.c[0] - c_true) < 3 * fit.c_std[0]
    assert abs(fit.damping - 0.01) < 0.001
    assert abs(fit.rolling - 0.002) < 5e-4


def test_chains_join_an_objects_windows_that_follow_each_other() -> None:
    """Windows are joined only within one object and only where one starts as the last ends:
    a window left out (no valid position) starts a new chain."""
    data, sc = _closed_loop_run(seed=0)
    meas = np.array(data.measured)
    meas[90:150, 1] = np.nan  # object 1 lost over samples 90-149: windows 80 and 120 left out
    problem = _Problem(type(data)(meas, data.commands, data.sample_time, data.delay), sc,
                       False, 40)
    chains = _chains(problem)
    for ch in chains:
        assert len({int(problem.objs[k]) for k in ch}) == 1
        starts = [int(problem.starts[k]) for k in ch]
        assert starts == sorted(starts)
        assert all(b - a == 40 for a, b in zip(starts[:-1], starts[1:], strict=True))
    per_object = {j: [[int(problem.starts[k]) for k in ch] for ch in chains
                      if problem.objs[ch[0]] == j] for j in range(4)}
    assert per_object[0] == [[0, 40, 80, 120, 160, 200]]
    assert len(per_object[1]) == 2  # split where the lost samples are
