"""``fieldplan track``: execute a plan in closed loop on the simulated platform.

Exit codes: 0 ok; 1 a contact (ball-ball, or with a static obstacle) happened or a run
failed; 2 bad input (raised as :class:`~fieldplan.errors.InputError` and printed in one line
by the main command line).

Any field and body of the model work; the default mismatch depends on the plan's field:
:data:`~fieldplan.tracking.settings.CLI_MISMATCH` for the monopole (its ``c``, ``b``),
:data:`~fieldplan.tracking.settings.CLI_MISMATCH_GENERIC` (a relative force gain) otherwise.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from .. import api
from ..errors import InputError
from ..tracking.settings import (
    CLI_DELAY,
    CLI_MISMATCH,
    CLI_MISMATCH_GENERIC,
    CLI_NOISE,
    MISMATCH_HELP,
    TrackSettings,
)

EXIT_OK, EXIT_CONTACT_OR_FAILED = 0, 1

_DESCRIPTION = """\
Execute PLAN.json in closed loop (paper III.B) on a simulated platform (any field and body of
the model: Magman's monopole coils, dielectrophoresis, plugins; point, drag or overdamped
bodies; 2D or 3D): velocity filter H(z) = (z-1)/(T z + Ts - T), LQR feedback around the
planned forces, actuator commands from a bounded least-squares allocation (DAQP; linearized
in the command for fields not linear in it) at every step, objects integrated at 1 ms.
"""

_EPILOG = (
    f"""\
default plant (the model mismatch is on unless --no-mismatch or --ideal):
  --mismatch {CLI_MISMATCH.describe()}
      c=+5 % and b=+2 % relative field-constant errors (b +2 % alone weakens a coil's
      peak force by ~9 %), c_spread=5 % per-ball spread drawn per run, viscous damping
      0.01 N s/m (a decay time m_e/d of about 0.6 s for a 10 mm ball), rolling resistance
      C_rr=0.002. A harsher plant: --mismatch c=0.1,b=0.05,damping=0.031
  fields other than the monopole: --mismatch {CLI_MISMATCH_GENERIC.describe()}
      (c, b, c_spread are the monopole's and refused there; damping and rolling act on
      bodies with mass only)
  --noise {CLI_NOISE:g} m (camera, per axis; on a workspace smaller than Magman's 0.2 m,
      0.1 % of its larger side)   --delay {CLI_DELAY} sample(s)

mismatch names (--mismatch sets only the names it gives; the others keep the default
above, or zero after --no-mismatch):
"""
    + "".join(f"  {k:9s} {v}\n" for k, v in MISMATCH_HELP.items())
    + """
exit codes: 0 ok, 1 a contact happened or a run failed, 2 bad input
"""
)


def register(subparsers: Any) -> None:
    """Add the ``track`` subcommand to the main parser's subparsers."""
    p = subparsers.add_parser(
        "track",
        help="execute a plan in closed loop on the simulated platform",
        description=_DESCRIPTION,
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("plan", metavar="PLAN.json", help="plan file written by 'fieldplan plan'")
    p.add_argument("-o", "--output", metavar="RUN.json", required=True, help="run file to write")
    p.add_argument(
        "--mismatch",
        metavar="NAME=VALUE,...",
        action="append",
        default=[],
        help="model mismatch of the simulated plant, e.g. c=0.1,b=0.05,damping=0.02 "
        "(repeatable; names listed below)",
    )
    p.add_argument(
        "--no-mismatch", action="store_true", help="plant field and dynamics equal the model"
    )
    p.add_argument(
        "--ideal", action="store_true", help="no mismatch, no noise, no delay (overrides those)"
    )
    p.add_argument(
        "--noise",
        type=float,
        metavar="SIGMA",
        default=None,
        help=f"camera noise standard deviation, m (default {CLI_NOISE:g})",
    )
    p.add_argument(
        "--delay",
        type=int,
        metavar="N",
        default=None,
        help=f"measurement delay, whole samples (default {CLI_DELAY})",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the first run (default 0)")
    p.add_argument(
        "--runs",
        type=int,
        default=1,
        metavar="K",
        help="K runs with seeds S..S+K-1 over the machine's cores; the run file holds the "
        "first run and the envelope of all",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="W",
        help="processes for --runs (default and maximum: the number of cores)",
    )
    p.add_argument("--plot", metavar="FILE.png", help="planned vs executed paths and errors")
    p.add_argument("--animate", metavar="FILE.gif|.mp4", help="animation of the run")
    g = p.add_argument_group("controller and allocation")
    g.add_argument(
        "--mode",
        choices=("feedback", "feedforward", "open_loop"),
        default="feedback",
        help="feedback (eq. 29, default), feedforward (K = 0) or open_loop (plan's commands)",
    )
    g.add_argument(
        "--lqr",
        choices=("force", "acceleration"),
        default="force",
        help="input of the LQR design model: force in N on the effective mass (default) or "
        "acceleration (per unit mass)",
    )
    g.add_argument(
        "--filter-time",
        type=float,
        default=None,
        metavar="T",
        help="velocity filter time constant, s (default 5 Ts: 0.05 s at Ts = 0.01 s)",
    )
    g.add_argument(
        "--delay-compensation",
        type=int,
        default=None,
        metavar="N",
        help="samples of delay the controller predicts over (default: the --delay value)",
    )
    g.add_argument(
        "--no-observer",
        action="store_true",
        help="no disturbance observer: the paper's controller (eq. 29) as written",
    )
    g.add_argument(
        "--allocator",
        choices=("daqp", "bvls"),
        default="daqp",
        help="allocation QP solver (default daqp)",
    )
    p.set_defaults(func=run_track)


def options_from_args(args: argparse.Namespace) -> api.TrackOptions:
    """The API's :class:`~fieldplan.api.TrackOptions` the command-line options describe."""
    return api.TrackOptions(
        mismatch=list(args.mismatch) or None,
        no_mismatch=args.no_mismatch,
        ideal=args.ideal,
        noise=args.noise,
        delay=args.delay,
        seed=args.seed,
        runs=args.runs,
        workers=args.workers,
        mode=args.mode,
        lqr=args.lqr,
        filter_time=args.filter_time,
        delay_compensation=args.delay_compensation,
        observer=not args.no_observer,
        allocator=args.allocator,
        log=_err,
    )


def _flag(exc: InputError, plan_path: str | None = None) -> InputError:
    """The API's error with the option named as the command line spells it (``--noise``)."""
    if exc.source in _FLAGS:
        return InputError("--" + exc.source.replace("_", "-"), exc.key, exc.problem)
    if exc.source == "plan" and plan_path is not None:
        return InputError(plan_path, exc.key, exc.problem)
    return exc


_FLAGS = {"mismatch", "ideal", "noise", "delay", "delay_compensation", "runs", "workers"}


def settings_from_args(args: argparse.Namespace, field_model: str = "monopole") -> TrackSettings:
    """The :class:`TrackSettings` the options describe (``InputError`` for bad values).

    ``field_model`` (the plan's ``[field] model``) picks the default mismatch."""
    try:
        return api.track_settings(options_from_args(args), field_model)
    except InputError as exc:
        raise _flag(exc) from None


def _err(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


#: Larger side of Magman's workspace, m: the default camera noise is stated for it.
MAGMAN_SIZE = api.MAGMAN_SIZE


def _check_output(path: str | None, option: str, suffixes: tuple[str, ...]) -> None:
    if path is None:
        return
    p = Path(path)
    if p.suffix.lower() not in suffixes:
        raise InputError(path, None, f"{option} needs a file ending in {' or '.join(suffixes)}")
    folder = p.parent if str(p.parent) else Path(".")
    if not folder.is_dir():
        raise InputError(path, None, f"folder {str(folder)!r} does not exist")


def run_track(args: argparse.Namespace) -> int:
    """Execute the ``track`` subcommand (through :func:`fieldplan.api.track`'s steps)."""
    from ..plan import load_plan

    settings_from_args(args)  # bad options before any file is read
    if args.runs < 1:
        raise InputError("--runs", None, f"must be at least 1, got {args.runs}")
    if args.workers is not None and args.workers < 1:
        raise InputError("--workers", None, f"must be at least 1, got {args.workers}")
    _check_output(args.output, "-o", (".json",))
    _check_output(args.plot, "--plot", (".png", ".pdf", ".svg"))
    _check_output(args.animate, "--animate", (".gif", ".mp4"))
    if args.animate and args.animate.lower().endswith(".mp4"):
        from ..plots.run import mp4_available

        if not mp4_available():
            raise InputError(
                args.animate, None, "MP4 needs ffmpeg, which is not installed; use a .gif"
            )
    plan = load_plan(args.plan)
    try:
        main, outcomes = api.track_outcomes(plan, options_from_args(args))
    except InputError as exc:
        raise _flag(exc, args.plan) from None
    failed = [o for o in outcomes if o.run is None]
    if main is None:
        return EXIT_CONTACT_OR_FAILED
    main.save(args.output)
    print(summary_table(main))
    if args.plot:
        from ..plots.run import plot_run

        plot_run(main, args.plot)
    if args.animate:
        from ..plots.run import animate_run

        animate_run(main, args.animate)
    contacts = sum(
        o.run.n_contacts + len(o.run.obstacle_contacts) for o in outcomes if o.run is not None
    )
    return EXIT_CONTACT_OR_FAILED if (contacts or failed) else EXIT_OK


def summary_table(run: Any) -> str:
    """The compact per-ball table and overall figures printed by ``fieldplan track``."""
    ens = run.ensemble
    lines = []
    if ens is None:
        lines.append(f"{'ball':>4} {'NRMSE %':>9} {'max err mm':>11} {'final err mm':>13}")
        for j in range(run.n_objects):
            lines.append(
                f"{j:>4} {100 * run.nrmse[j]:9.3f} {1e3 * run.max_error[j]:11.2f} "
                f"{1e3 * run.final_error[j]:13.2f}"
            )
        lines.append(f"mean {100 * float(np.mean(run.nrmse)):9.3f}")
    else:
        k = ens.runs
        lines.append(
            f"{'ball':>4} {'NRMSE % (seed ' + str(run.settings.get('seed')) + ')':>18} "
            f"{'mean of ' + str(k):>11} {'min..max':>15} {'max err mm':>11} {'final err mm':>13}"
        )
        for j in range(run.n_objects):
            col = 100 * ens.nrmse[:, j]
            lines.append(
                f"{j:>4} {100 * run.nrmse[j]:18.3f} {col.mean():11.3f} "
                f"{col.min():7.3f}..{col.max():<7.3f} {1e3 * run.max_error[j]:11.2f} "
                f"{1e3 * run.final_error[j]:13.2f}"
            )
        lines.append(
            f"mean {100 * float(np.mean(run.nrmse)):18.3f} {100 * float(np.mean(ens.nrmse)):11.3f}"
        )
    clear = run.min_clearance
    lines.append(
        f"contacts {run.n_contacts}"
        + (f" (all runs: {int(ens.contacts.sum())})" if ens is not None else "")
        + (
            f", obstacle contacts {len(run.obstacle_contacts)}"
            if run.scenario.get("obstacles")
            else ""
        )
        + f", saturated steps {run.saturated_steps}/{len(run.saturated)}"
        + (f" (all runs: {int(ens.saturated_steps.sum())})" if ens is not None else "")
        + (f", min clearance {1e3 * clear:.2f} mm" if math.isfinite(clear) else "")
        + f", allocation median {run.allocation_median_ms:.3f} ms"
        + (f", failed runs {ens.failed}" if ens is not None and ens.failed else "")
        + (f", allocation fallbacks {run.allocation_fallbacks}" if run.allocation_fallbacks else "")
    )
    return "\n".join(lines)
