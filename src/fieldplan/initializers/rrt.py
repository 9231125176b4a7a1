"""The RRT initializer of Algorithm 1: one collision-free joint path from OMPL,
parametrized per object on ``[0, 1]`` by a smoothing spline and sampled at the knots.

RRT-Connect paths in the joint space of ``M`` objects wander, even after OMPL's
simplification, and the NLP keeps the homotopy class of its initial guess. So the
initializer plans with ``tries`` consecutive seeds and keeps the path with the smallest
total length (the sum over objects of their path lengths); this stays deterministic.
"""

from __future__ import annotations

import numpy as np

from ..scenario import Scenario
from .rrt_paths import JointPath, RRTFailure, plan_joint_path, sample_path


def path_length(path: JointPath) -> float:
    """Sum over objects of the length of their piecewise-linear path, m."""
    w = np.asarray(path.waypoints)
    return float(np.sum(np.linalg.norm(np.diff(w, axis=0), axis=2)))


class RRTInitializer:
    """Collision-free paths in the joint configuration space (OMPL RRT-Connect)."""

    name = "rrt"

    def __init__(self, time_limit: float = 10.0, planner: str = "rrtconnect", tries: int = 8):
        self.time_limit = time_limit
        self.planner = planner
        self.tries = tries

    def best_path(self, scenario: Scenario, seed: int) -> JointPath:
        """The shortest of ``tries`` joint paths planned with seeds ``seed, seed + 1, ...``."""
        lo, hi = scenario.center_bounds()
        best: JointPath | None = None
        best_len = np.inf
        last_error: RRTFailure | None = None
        for k in range(self.tries):
            try:
                path = plan_joint_path(
                    scenario.starts(),
                    scenario.goals(),
                    scenario.radii(),
                    scenario.plan.safety_margin,
                    lo,
                    hi,
                    seed=seed + k,
                    time_limit=self.time_limit if best is None else self.time_limit / 4,
                    planner=self.planner,
                )
            except RRTFailure as exc:
                last_error = exc
                continue
            length = path_length(path)
            if length < best_len:
                best, best_len = path, length
        if best is None:
            assert last_error is not None
            raise last_error
        return best

    def positions(self, scenario: Scenario, n_knots: int, seed: int) -> np.ndarray:
        return sample_path(self.best_path(scenario, seed), n_knots)
