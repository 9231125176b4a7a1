"""Small inline pictures for notebook display (``_repr_html_`` of scenarios, plans, runs).

A thumbnail is a PNG of a few kilobytes: the workspace, the actuators as dots, each
object's path (solid), an optional second path (dashed, e.g. the plan under a run), the
starts as filled discs and the goals as outlines. It takes plain arrays, so it knows
nothing about plans or runs.
"""

from __future__ import annotations

import base64
import io
from collections.abc import Sequence

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from .common import object_colors

#: Side of a thumbnail, inches, and its resolution: 2.2 in at 64 dpi is 141 px.
SIZE, DPI = 2.2, 64


def thumbnail_png(
    workspace: tuple[Sequence[float], Sequence[float]],
    actuators: np.ndarray,
    radii: np.ndarray,
    paths: np.ndarray,
    dashed: np.ndarray | None = None,
) -> bytes:
    """A small picture of objects moving on a platform, as PNG bytes.

    Parameters
    ----------
    workspace
        Lower and upper corner, m (the first two axes are drawn).
    actuators
        ``(A, D)`` actuator positions, m.
    radii
        ``(M,)`` object radii, m.
    paths
        ``(N, M, D)`` positions: drawn solid, the start filled and the end outlined.
    dashed
        ``(N', M, D)`` further positions drawn dashed (e.g. the plan under a run).

    Returns
    -------
    bytes
        The PNG image.
    """
    fig = Figure(figsize=(SIZE, SIZE))
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    lo, hi = workspace
    ax.add_patch(
        Rectangle((lo[0], lo[1]), hi[0] - lo[0], hi[1] - lo[1], fc="#f4f4f4", ec="#999", lw=0.8)
    )
    act = np.asarray(actuators, dtype=float)
    if act.size:
        ax.plot(act[:, 0], act[:, 1], ".", color="#bbb", ms=2.5)
    colors = object_colors(len(radii))
    p = np.asarray(paths, dtype=float)
    for j, r in enumerate(radii):
        c = colors[j]
        if dashed is not None:
            d = np.asarray(dashed, dtype=float)
            ax.plot(d[:, j, 0], d[:, j, 1], "--", color=c, lw=0.8, alpha=0.7)
        ax.plot(p[:, j, 0], p[:, j, 1], "-", color=c, lw=1.2)
        ax.add_patch(Circle((p[0, j, 0], p[0, j, 1]), r, fc=c, ec="none", alpha=0.6))
        ax.add_patch(Circle((p[-1, j, 0], p[-1, j, 1]), r, fc="none", ec=c, lw=1.0))
    pad = 0.02 * max(hi[0] - lo[0], hi[1] - lo[1])
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.axis("off")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    return buf.getvalue()


def png_img_tag(png: bytes, alt: str) -> str:
    """An ``<img>`` tag with the PNG inline (base64).

    Parameters
    ----------
    png
        The image.
    alt
        Its alternative text.

    Returns
    -------
    str
        The HTML tag.
    """
    data = base64.b64encode(png).decode("ascii")
    return f'<img src="data:image/png;base64,{data}" alt="{alt}" style="max-width:160px"/>'
