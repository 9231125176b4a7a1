"""Progress of a solve, as the solvers report it and the terminal shows it."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import TextIO


@dataclass(frozen=True)
class Progress:
    """One solver iteration, as shown on the terminal.

    Attributes
    ----------
    iteration, objective, infeasibility, elapsed
        Iteration number, cost, largest constraint violation (scaled), seconds since start.
    """

    iteration: int
    objective: float
    infeasibility: float
    elapsed: float


class ProgressPrinter:
    """Prints a progress table to a stream (stderr by default), every ``every`` iterations."""

    def __init__(self, stream: TextIO | None = None, every: int = 1) -> None:
        self.stream = stream or sys.stderr
        self.every = every
        self._header = False

    def __call__(self, p: Progress) -> None:
        if not self._header:
            print(f"{'iter':>5} {'objective':>13} {'infeas':>10} {'elapsed':>9}", file=self.stream)
            self._header = True
        if p.iteration % self.every == 0:
            print(
                f"{p.iteration:5d} {p.objective:13.6g} {p.infeasibility:10.2e} {p.elapsed:8.2f}s",
                file=self.stream,
                flush=True,
            )


__all__ = ["Progress", "ProgressPrinter"]
