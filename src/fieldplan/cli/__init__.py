"""The ``fieldplan`` command line.

Exit codes: 0 success (plan solved, check passed), 1 not solved or check failed (the best
iterate is still written), 2 bad input (one line on stderr naming the file, key and problem).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

# One BLAS / OpenMP thread per process, set before NumPy or CasADi load OpenBLAS: measured
# on the eight-ball solve on a 2-core machine, OpenBLAS's worker threads (CasADi's MUMPS,
# NumPy) spent 8 s of 18 s CPU spinning in the kernel for the same 9.5 s wall time as one
# thread; the cores are better used by parallel runs (`track --runs`, `sweep`, `bench`).
# A value the user set is kept.
for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

from ..errors import InputError  # noqa: E402 - after the thread settings

EXIT_OK, EXIT_NOT_SOLVED, EXIT_BAD_INPUT = 0, 1, 2


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors in one line with exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand registered."""
    from . import bench, info, plan_cmds, platform_cmds, robust, track, view

    parser = _Parser(
        prog="fieldplan",
        description="Plan and execute collision-free motions of many objects moved at the "
        "same time by one actuator-shaped field (Magman: steel balls on a coil grid).",
    )
    from .. import __version__

    parser.add_argument("--version", action="version", version=f"fieldplan {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    plan_cmds.register(sub)
    track.register(sub)
    robust.register(sub)
    bench.register(sub)
    info.register(sub)
    view.register(sub)
    platform_cmds.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns (and, as a script, exits with) the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        code = int(args.func(args))
    except InputError as exc:
        print(f"fieldplan: error: {exc}", file=sys.stderr)
        code = EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("fieldplan: interrupted", file=sys.stderr)
        code = 130
    except BrokenPipeError:  # e.g. `fieldplan show plan.json | head`
        try:
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - silence the final flush
        except OSError:
            pass
        code = 0
    return code


def run() -> None:
    """Console entry point: exits without the interpreter's teardown once OMPL was loaded,
    so that its bindings' harmless 'leaked instances' messages never reach the terminal."""
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    if "ompl" in sys.modules:
        os._exit(code)
    sys.exit(code)
