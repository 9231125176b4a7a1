"""Calibration over shooting windows of growing length (the continuation of
:func:`fieldplan.platform.calibration.calibrate`): the lengths, the states carried from one
length to the next, the progress per length, and the noisy fit against the truth."""

from __future__ import annotations

from functools import cache
from typing import Any

import numpy as np
import pytest

from fieldplan.errors import InputError
from fieldplan.platform.calibration import (
    _Problem,
    _window_states,
    calibrate,
    recorded_run,
    window_lengths,
)
from fieldplan.scenario import Scenario, scenario_from_dict
from fieldplan.tracking import ControllerSettings, Mismatch, PlantSettings, TrackSettings, track
from fieldplan.tracking.problems import demo_scenario, synthetic_plan


@cache
def _recorded(noise: float, seed: int = 0) -> tuple[Any, Scenario, Any]:
    plan = synthetic_plan(demo_scenario("four"))
    plant = PlantSettings(
        mismatch=Mismatch(c=0.05, b=0.02, c_spread=0.0, damping=0.01), noise=noise, delay=1
    )
    s = TrackSettings(plant=plant, controller=ControllerSettings(delay_compensation=1),
                      settle=0.5)
    run = track(plan, s, seed=seed)
    return recorded_run(run.to_dict(), "run"), scenario_from_dict(plan.scenario), run


def test_window_lengths_double_up_to_the_longest() -> None:
    assert window_lengths(20, 80) == (20, 40, 80)
    assert window_lengths(20, 100) == (20, 40, 80, 100)
    assert window_lengths(20, 20) == (20,)
    for bad in ((1, 10), (30, 20)):
        with pytest.raises(InputError):
            window_lengths(*bad)


def test_states_carried_to_longer_windows_are_the_true_states() -> None:
    """Noise-free: the states a fit over 20-sample windows gives at the starts of 40-sample
    windows (a window's start, or a sample simulated from one) are the plant's."""
    data, sc, run = _recorded(0.0)
    problem = _Problem(data, sc, False, 20)
    theta = np.concatenate([[0.05, 0.02, 0.01, 0.0], problem.x0])  # c, b, damping, rolling
    n = problem.n_phys
    from scipy.optimize import least_squares

    # the window states alone, at the true constants (the physics held fixed)
    def res(x: np.ndarray) -> np.ndarray:
        return problem.residuals(np.concatenate([theta[:n], x]))

    theta[n:] = least_squares(res, problem.x0, jac_sparsity=problem.sparsity()[:, n:]).x
    states = _window_states(problem, theta, 40)
    assert {s for _, s in states} >= {0, 40, 80, 120}
    for (j, s), x in states.items():
        true = run.actual[s, j]
        np.testing.assert_allclose(x[:2], true[0::2], atol=1e-6)
        np.testing.assert_allclose(x[2:], true[1::2], atol=2e-3)  # central difference, m/s


def test_calibrate_reports_each_window_length_and_keeps_what_the_run_allows() -> None:
    data, sc, _ = _recorded(0.0)
    seen: list[int] = []
    fit = calibrate(data, sc, per_object="no", window=20, longest=320,
                    progress=lambda w, f: seen.append(w))
    span = len(data.measured) - 1 - data.delay  # 1.5 s: 149 samples
    assert fit.windows == (20, 40, 80)  # 160 and 320 do not fit the run
    assert seen == [20, 40, 80, 80]  # the last: the 80-sample windows joined
    assert all(w <= span for w in seen)
    np.testing.assert_allclose(fit.c / fit.nominal_c, 1.05, rtol=2e-3)
    np.testing.assert_allclose(fit.b / fit.nominal_b, 1.02, rtol=2e-3)
    assert "windows of 20, 40, 80 samples" in fit.report()


def test_noisy_fit_over_longer_windows_is_within_its_stated_uncertainty() -> None:
    """0.2 mm camera noise: the constants after the longest windows are within three stated
    standard deviations of the truth, and the stated deviation of c shrinks from the
    20-sample windows to the longest."""
    data, sc, _ = _recorded(2e-4, seed=1)
    stages: dict[int, Any] = {}
    fit = calibrate(data, sc, per_object="no", progress=lambda w, f: stages.setdefault(w, f))
    c_true, b_true = 1.05 * fit.nominal_c[0], 1.02 * fit.nominal_b[0]
    assert abs(fit.c[0] - c_true) < 3 * fit.c_std[0] + 1e-3 * c_true
    assert abs(fit.b[0] - b_true) < 3 * fit.b_std[0] + 1e-3 * b_true
    assert fit.c_std[0] < stages[20].c_std[0]
