"""The library of standard problems, shared by tests, benchmarks, examples and the CLI.

Every function returns a validated :class:`~fieldplan.scenario.Scenario` on a Magman-like
platform (10 mm steel balls, monopole field, 25 mm coil pitch).
"""

from __future__ import annotations

import math
from typing import Any

from .scenario import MAGMAN, Scenario, scenario_from_dict

BALL = {"radius": 0.005, "mass": 0.00419}


def _doc(
    name: str,
    objects: list[dict[str, Any]],
    grid: tuple[int, int] = (8, 8),
    horizon: float = 2.0,
    sample_time: float = 0.01,
    **plan: Any,
) -> dict[str, Any]:
    pitch = MAGMAN["platform"]["pitch"]
    return {
        "name": name,
        "platform": {
            "preset": "magman",
            "grid": list(grid),
            "workspace": [
                [-pitch / 2, -pitch / 2],
                [(grid[0] - 0.5) * pitch, (grid[1] - 0.5) * pitch],
            ],
        },
        "objects": objects,
        "plan": {"horizon": horizon, "sample_time": sample_time, **plan},
    }


def single_ball(**plan: Any) -> Scenario:
    """Paper IV.A: one ball across the 8 x 8 platform in 1 s, stopping at the end."""
    plan = {"init": "linear", "horizon": 1.0, **plan}
    obj = {**BALL, "start": [0.0, 0.0875], "goal": [0.175, 0.0875]}
    return scenario_from_dict(_doc("single_ball", [obj], **plan), "single_ball")


def rearrange8(**plan: Any) -> Scenario:
    """Paper IV.B: eight balls on the border move to the opposite ball's place in 2 s."""
    e = 0.175
    pairs = [
        ((0.025, 0.0), (0.025, e)),
        ((0.15, 0.0), (0.15, e)),
        ((e, 0.025), (0.0, 0.025)),
        ((e, 0.15), (0.0, 0.15)),
        ((0.15, e), (0.15, 0.0)),
        ((0.025, e), (0.025, 0.0)),
        ((0.0, 0.15), (e, 0.15)),
        ((0.0, 0.025), (e, 0.025)),
    ]
    objs = [{**BALL, "start": list(s), "goal": list(g)} for s, g in pairs]
    return scenario_from_dict(_doc("rearrange8", objs, **plan), "rearrange8")


def swap_line(
    m: int = 2,
    grid: tuple[int, int] = (4, 4),
    horizon: float = 1.0,
    sample_time: float = 0.02,
    **plan: Any,
) -> Scenario:
    """``m`` balls in a row along x swap end for end (ball ``j`` goes to ball ``m-1-j``'s
    place): head-on encounters that the straight-line guess does not resolve."""
    pitch = MAGMAN["platform"]["pitch"]
    width = (grid[0] - 1) * pitch
    y = (grid[1] - 1) * pitch / 2
    xs = [width * j / max(m - 1, 1) for j in range(m)]
    objs = [
        {**BALL, "start": [xs[j], y], "goal": [xs[m - 1 - j], y + (0.0 if m > 1 else 0.0)]}
        for j in range(m)
    ]
    plan = {"init": "linear", **plan}
    return scenario_from_dict(
        _doc(f"swap{m}", objs, grid=grid, horizon=horizon, sample_time=sample_time, **plan),
        f"swap{m}",
    )


def ring(
    m: int,
    grid: tuple[int, int] = (8, 8),
    horizon: float = 2.0,
    sample_time: float = 0.01,
    **plan: Any,
) -> Scenario:
    """``m`` balls evenly on a circle inside the platform, each moving to the diametrically
    opposite place (everyone meets near the center: a hard, symmetric case)."""
    pitch = MAGMAN["platform"]["pitch"]
    cx = (grid[0] - 1) * pitch / 2
    cy = (grid[1] - 1) * pitch / 2
    rad = min(cx, cy) - 0.3 * pitch
    objs = []
    for j in range(m):
        a = 2 * math.pi * j / m + 0.1
        s = [cx + rad * math.cos(a), cy + rad * math.sin(a)]
        g = [cx - rad * math.cos(a), cy - rad * math.sin(a)]
        objs.append({**BALL, "start": s, "goal": g})
    return scenario_from_dict(
        _doc(f"ring{m}", objs, grid=grid, horizon=horizon, sample_time=sample_time, **plan),
        f"ring{m}",
    )


def border_swap(
    m: int,
    grid: tuple[int, int] = (8, 8),
    horizon: float = 2.0,
    sample_time: float = 0.01,
    **plan: Any,
) -> Scenario:
    """``m`` balls on the border of the coil grid (``m`` a multiple of 4), each moving to the
    place of the ball on the opposite side; ``m = 8`` on 8 x 8 is :func:`rearrange8`."""
    if m % 4:
        raise ValueError("border_swap needs a multiple of 4 balls")
    pitch = MAGMAN["platform"]["pitch"]
    ex = (grid[0] - 1) * pitch
    ey = (grid[1] - 1) * pitch
    k = m // 4
    # k places per side, on coils, away from the corners
    xs = [pitch * round(1 + (grid[0] - 3) * i / max(k - 1, 1)) for i in range(k)]
    ys = [pitch * round(1 + (grid[1] - 3) * i / max(k - 1, 1)) for i in range(k)]
    if k == 2:
        xs = [pitch, ex - pitch]
        ys = [pitch, ey - pitch]
    objs = []
    for x in xs:
        objs.append({**BALL, "start": [x, 0.0], "goal": [x, ey]})
        objs.append({**BALL, "start": [x, ey], "goal": [x, 0.0]})
    for y in ys:
        objs.append({**BALL, "start": [0.0, y], "goal": [ex, y]})
        objs.append({**BALL, "start": [ex, y], "goal": [0.0, y]})
    return scenario_from_dict(
        _doc(f"border{m}", objs, grid=grid, horizon=horizon, sample_time=sample_time, **plan),
        f"border{m}",
    )
