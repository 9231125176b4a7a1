"""Figures and animations of executed runs (:class:`~fieldplan.tracking.run.Run`).

- :func:`plot_run_paths`: planned (dashed) and executed (solid) paths on the platform with its
  coils, one colour per ball (paper Fig. 7).
- :func:`plot_run_errors`: position error over time, with the envelope of several runs as a
  grey band (paper Fig. 5).
- :func:`plot_run`: both side by side, optionally saved.
- :func:`animate_run`: the balls moving over the coil grid, each coil shaded by its command,
  planned paths faint behind; GIF (matplotlib's PillowWriter) or MP4 (matplotlib's ffmpeg
  writer, pointed at the ffmpeg binary of the pinned ``imageio-ffmpeg`` wheel: no system
  ffmpeg is needed).

Any workspace dimension and actuator layout: in 3D the figures show the x-y projection (and
say so in their titles), an explicit actuator list (no grid) is drawn as it is, and static
obstacles of the run's scenario (discs, boxes) are drawn in grey.

Only :class:`matplotlib.figure.Figure` is used (headless). The plots read runs, never change them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from .common import draw_objects, draw_platform, object_colors, workspace_of

_ENVELOPE = "0.75"


def _workspace(run: Any) -> tuple[tuple[float, float], tuple[float, float]]:
    return workspace_of(run.scenario, run.actuators)


def _bounds(run: Any) -> tuple[float, float]:
    try:
        lo, hi = run.scenario["platform"]["command_bounds"]
        return float(lo), float(hi)
    except (KeyError, TypeError, ValueError):
        return 0.0, 1.0


def _dim(run: Any) -> int:
    return int(np.shape(run.reference)[-1] // 2)


def _projection(run: Any) -> str:
    """``" (x-y projection)"`` for a 3D run, else nothing."""
    return " (x-y projection)" if _dim(run) == 3 else ""


def _draw_obstacles(ax: Axes, run: Any) -> None:
    """Static obstacles of the run's scenario, in the x-y plane."""
    try:
        obstacles = list(run.scenario.get("obstacles", []))
    except AttributeError:
        return
    for ob in obstacles:
        try:
            if ob.get("shape") in ("disc", "sphere"):
                c = ob["center"]
                patch: Any = Circle((float(c[0]), float(c[1])), float(ob["radius"]))
            elif ob.get("shape") == "box":
                lo, hi = ob["lower"], ob["upper"]
                patch = Rectangle(
                    (float(lo[0]), float(lo[1])),
                    float(hi[0]) - float(lo[0]),
                    float(hi[1]) - float(lo[1]),
                )
            else:
                continue
        except (KeyError, TypeError, ValueError, IndexError):
            continue
        patch.set(facecolor="0.55", edgecolor="0.3", alpha=0.6, zorder=1.5)
        ax.add_patch(patch)


def _executed(run: Any) -> np.ndarray:
    """``(N, M, D)`` executed positions: the true state, or the camera where it is unknown."""
    act = np.asarray(run.actual)[..., 0::2]
    return act if np.all(np.isfinite(act)) else np.asarray(run.measured)


def plot_run_paths(run: Any, ax: Axes | None = None) -> Axes:
    """Planned (dashed) vs executed (solid) paths over the platform, one colour per ball."""
    if ax is None:
        ax = Figure(figsize=(6.0, 6.0), layout="constrained").add_subplot()
    draw_platform(ax, run.actuators, _workspace(run), command_bounds=_bounds(run))
    _draw_obstacles(ax, run)
    ref = np.asarray(run.reference)[..., 0::2]
    exe = _executed(run)
    colors = object_colors(run.n_objects)
    for j in range(run.n_objects):
        ax.plot(ref[:, j, 0], ref[:, j, 1], "--", color=colors[j], lw=1.2, zorder=2)
        ax.plot(exe[:, j, 0], exe[:, j, 1], "-", color=colors[j], lw=1.8, zorder=3)
        ax.plot(*ref[0, j, :2], "o", ms=3, mfc="white", mec=colors[j], zorder=5)
    tracked = getattr(run, "tracked", None)
    if tracked is not None:
        tr = np.asarray(tracked)[..., 0::2]
        for j in range(run.n_objects):
            ax.plot(tr[:, j, 0], tr[:, j, 1], ":", color=colors[j], lw=1.2, zorder=2.5)
        ax.plot([], [], "k:", lw=1.2, label="in force (replanned)")
    draw_objects(ax, exe[-1], run.radii, colors, alpha=0.85)
    _draw_disturbances_on_paths(ax, run, exe)
    ax.plot([], [], "k--", lw=1.2, label="planned")
    ax.plot([], [], "k-", lw=1.8, label="executed")
    ax.legend(loc="upper right", fontsize=8, framealpha=0.9)
    ax.set_title(
        f"planned vs executed{_projection(run)}, mean NRMSE {100 * float(np.mean(run.nrmse)):.2f} %"
    )
    return ax


def _sample(run: Any, t: float) -> int:
    times = np.asarray(run.times)
    return min(max(int(np.searchsorted(times, t - 1e-9)), 0), len(times) - 1)


def _draw_disturbances_on_paths(ax: Axes, run: Any, exe: np.ndarray) -> None:
    """Kicks as arrows (their dv) where they hit, sticks as crosses, drifts as arrows (their
    force) at the start."""
    dists = list(getattr(run, "disturbances", ()) or ())
    if not dists:
        return
    lo, hi = _workspace(run)
    span = max(hi[0] - lo[0], hi[1] - lo[1])
    for d in dists:
        j = int(d.get("object", -1))
        if not 0 <= j < run.n_objects:
            continue
        kind = d.get("kind")
        if kind == "kick":
            k = _sample(run, float(d["t"]))
            vec = np.asarray(d["dv"], dtype=float)[:2]
            where = exe[k, j, :2]
        elif kind == "drift":
            vec = np.asarray(d["force"], dtype=float)[:2]
            where = exe[0, j, :2]
        else:
            k0, k1 = _sample(run, float(d["t0"])), _sample(run, float(d["t1"]))
            ax.plot(*exe[k0, j, :2], "x", color="crimson", ms=9, mew=2, zorder=7)
            ax.annotate(
                f"stick {float(d['t0']):g}-{float(d['t1']):g} s", tuple(exe[k1, j, :2]), fontsize=7,
                color="crimson", xytext=(4, -10), textcoords="offset points", zorder=7,
            )
            continue
        norm = float(np.linalg.norm(vec))
        if norm == 0:
            continue
        arrow = 0.08 * span * vec / norm
        ax.annotate(
            "", xy=tuple(where + arrow), xytext=tuple(where), zorder=7,
            arrowprops={"arrowstyle": "-|>", "color": "crimson", "lw": 1.8},
        )
        label = f"kick {norm:g} m/s" if kind == "kick" else f"drift {1e3 * norm:.3g} mN"
        ax.annotate(label, tuple(where + arrow), fontsize=7, color="crimson", zorder=7,
                    xytext=(3, 3), textcoords="offset points")


def _draw_events_in_time(ax: Axes, run: Any) -> None:
    """Kicks (red dashed), sticks (red band), takeovers of replanned plans (grey), the
    plan's end (black dotted)."""
    for d in list(getattr(run, "disturbances", ()) or ()):
        if d.get("kind") == "kick":
            ax.axvline(float(d["t"]), color="crimson", ls="--", lw=1.0, zorder=2)
        elif d.get("kind") == "stick":
            ax.axvspan(float(d["t0"]), float(d["t1"]), color="crimson", alpha=0.12, lw=0)
    takeovers = [e["takeover"] for e in getattr(run, "replans", ()) if e.get("takeover")]
    for i, t in enumerate(takeovers):
        ax.axvline(float(t), color="0.55", lw=0.6, zorder=1,
                   label="replanned plan takes over" if i == 0 else None)
    end = getattr(run, "plan_end", None)
    if end is not None and end < float(np.asarray(run.times)[-1]) - 1e-9:
        ax.axvline(float(end), color="k", ls=":", lw=1.0, label="plan's end")


def plot_run_errors(run: Any, ax: Axes | None = None) -> Axes:
    """Position error (mm) over time per ball; several runs add a grey min-max envelope."""
    if ax is None:
        ax = Figure(figsize=(7.0, 4.0), layout="constrained").add_subplot()
    t = np.asarray(run.times)
    err = run.errors()
    tracked = getattr(run, "tracked", None)
    if tracked is not None:  # replanned: the error against the reference in force
        err = np.linalg.norm(
            np.asarray(run.actual)[..., 0::2] - np.asarray(tracked)[..., 0::2], axis=-1
        )
    colors = object_colors(run.n_objects)
    ens = run.ensemble
    if ens is not None:
        for j in range(run.n_objects):
            ax.fill_between(
                t,
                1e3 * ens.error_low[:, j],
                1e3 * ens.error_high[:, j],
                color=_ENVELOPE,
                alpha=0.5,
                lw=0,
                zorder=1,
            )
        ax.fill_between(
            [], [], [], color=_ENVELOPE, alpha=0.5, lw=0, label=f"envelope of {ens.runs} runs"
        )
    for j in range(run.n_objects):
        ax.plot(
            t,
            1e3 * err[:, j],
            color=colors[j],
            lw=1.4,
            zorder=3,
            label=f"ball {j}" if run.n_objects <= 8 else None,
        )
    _draw_events_in_time(ax, run)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("position error [mm]")
    ax.set_xlim(t[0], t[-1])
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=2, loc="upper left")
    ax.set_title(
        "tracking error |p - p*|" + (" (p*: the reference in force)" if tracked is not None else "")
    )
    return ax


def plot_run(run: Any, path: str | Path | None = None) -> Figure:
    """Paths and errors side by side; written to ``path`` when given."""
    fig = Figure(figsize=(12.0, 5.6), layout="constrained")
    a, b = fig.subplots(1, 2, width_ratios=[1.0, 1.15])
    plot_run_paths(run, a)
    plot_run_errors(run, b)
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def ffmpeg_path() -> str | None:
    """The ffmpeg binary for MP4: ``imageio-ffmpeg``'s (its ``IMAGEIO_FFMPEG_EXE`` variable,
    else the binary its wheel ships), else matplotlib's ``animation.ffmpeg_path`` where that
    program exists; ``None`` when there is none."""
    import shutil

    import matplotlib

    try:
        import imageio_ffmpeg

        exe = imageio_ffmpeg.get_ffmpeg_exe()
        if exe and shutil.which(exe):
            return str(exe)
    except (ImportError, RuntimeError):
        pass
    found = shutil.which(str(matplotlib.rcParams["animation.ffmpeg_path"]))
    return found


def mp4_available() -> bool:
    """True when an MP4 can be written (see :func:`ffmpeg_path`)."""
    return ffmpeg_path() is not None


def animate_run(
    run: Any,
    path: str | Path,
    fps: float = 25.0,
    dpi: float = 72.0,
    size: float = 4.0,
) -> int:
    """Write an animation of the run; returns the number of frames.

    The run's samples (100 per second at ``Ts = 10 ms``) are subsampled to about ``fps``
    frames per second, so a GIF of a 2 s run has ~50 frames of ``size * dpi`` pixels.
    ``.gif`` is written with PillowWriter, ``.mp4`` with matplotlib's ffmpeg writer and the
    binary of :func:`ffmpeg_path` (ValueError when there is none).
    """
    from matplotlib import animation
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"animation must be .gif or .mp4, not {suffix!r}")
    ffmpeg = ffmpeg_path() if suffix == ".mp4" else None
    if suffix == ".mp4" and ffmpeg is None:
        raise ValueError("MP4 needs ffmpeg, which is not installed; write a .gif")
    times = np.asarray(run.times)
    ts = float(times[1] - times[0]) if len(times) > 1 else 1.0
    step = max(1, int(round(1.0 / (fps * ts))))
    frames = list(range(0, len(times), step))
    if frames[-1] != len(times) - 1:
        frames.append(len(times) - 1)

    fig = Figure(figsize=(size, size), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    plat = draw_platform(
        ax,
        run.actuators,
        _workspace(run),
        command_bounds=_bounds(run),
        commands=np.asarray(run.commands)[0],
    )
    coils = plat.coils if hasattr(plat, "coils") else plat[1]
    _draw_obstacles(ax, run)
    if _projection(run):
        ax.set_title("x-y projection", fontsize=9)
    ref = np.asarray(run.reference)[..., 0::2]
    exe = _executed(run)
    colors = object_colors(run.n_objects)
    for j in range(run.n_objects):
        ax.plot(ref[:, j, 0], ref[:, j, 1], "--", color=colors[j], lw=0.8, alpha=0.35, zorder=2)
    trails = [
        ax.plot([], [], "-", color=colors[j], lw=1.2, zorder=3)[0] for j in range(run.n_objects)
    ]
    balls = draw_objects(ax, exe[0], run.radii, colors)
    label = ax.text(0.02, 0.98, "", transform=ax.transAxes, va="top", fontsize=9)
    cmds = np.asarray(run.commands)

    def update(k: int) -> list[Any]:
        coils.set_array(cmds[min(k, len(cmds) - 1)])
        for j, c in enumerate(balls):
            c.set_center((float(exe[k, j, 0]), float(exe[k, j, 1])))
            trails[j].set_data(exe[: k + 1, j, 0], exe[: k + 1, j, 1])
        label.set_text(f"t = {times[k]:.2f} s")
        return [coils, *balls, *trails, label]

    fig.canvas.draw()  # lay the figure out once, then keep that layout for every frame
    fig.set_layout_engine("none")
    anim = animation.FuncAnimation(fig, update, frames=frames, blit=False)
    fps_out: Any = 1.0 / (step * ts)  # matplotlib takes a float, its stubs say int
    if suffix == ".gif":
        writer: Any = animation.PillowWriter(fps=fps_out)
        anim.save(str(path), writer=writer, dpi=dpi)
    else:
        import matplotlib

        # the writer reads the binary's path from rcParams when it starts
        with matplotlib.rc_context({"animation.ffmpeg_path": ffmpeg}):
            writer = animation.FFMpegWriter(fps=fps_out)
            anim.save(str(path), writer=writer, dpi=dpi)
    return len(frames)
