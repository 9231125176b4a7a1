"""Figures of plans and platforms (matplotlib, headless-safe: no ``pyplot``).

Everything is drawn in SI data coordinates (m, s, N); tick labels show mm and mN.

- :func:`plot_plan`: one summary figure (paths, command heat map, forces), optionally saved.
- :func:`plot_paths`: planned paths on the platform (paper Figs. 6-7).
- :func:`plot_forces_commands`: position, force and nearby coil commands (paper Fig. 4).
- :func:`plot_command_heatmap`: every coil command over time.
- :func:`save_plan_figures`: the three figures above as ``<stem>_*.png``.
- :func:`draw_platform`, :func:`draw_objects`, :func:`object_colors`: building blocks, also
  for animations.
"""

from __future__ import annotations

from .common import (
    COMMAND_CMAP,
    PlatformArtists,
    draw_objects,
    draw_obstacles,
    draw_platform,
    grid_indices,
    infer_pitch,
    object_colors,
    set_force_axis,
    set_length_axis,
)
from .plan import (
    near_coils,
    plot_command_heatmap,
    plot_forces_commands,
    plot_paths,
    plot_plan,
    save_figure,
    save_plan_figures,
)

__all__ = [
    "COMMAND_CMAP",
    "PlatformArtists",
    "draw_objects",
    "draw_obstacles",
    "draw_platform",
    "grid_indices",
    "infer_pitch",
    "near_coils",
    "object_colors",
    "plot_command_heatmap",
    "plot_forces_commands",
    "plot_paths",
    "plot_plan",
    "save_figure",
    "save_plan_figures",
    "set_force_axis",
    "set_length_axis",
]
