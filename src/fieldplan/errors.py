"""Exceptions that the command line turns into one-line messages."""

from __future__ import annotations

from typing import Any


class FieldplanError(Exception):
    """Base class of fieldplan's own errors."""


class InputError(FieldplanError):
    """Bad input: a file, a key or a value that cannot be used.

    Parameters
    ----------
    source
        The file (or other origin) the input came from.
    key
        The dotted key or object the problem is about, e.g. ``objects[3].radius``.
    problem
        The problem in plain words.
    """

    def __init__(self, source: str, key: str | None, problem: str) -> None:
        self.source = str(source)
        self.key = key
        self.problem = problem
        where = f"{self.source}: {key}: " if key else f"{self.source}: "
        super().__init__(where + problem)


class UnknownOptionError(InputError, TypeError):
    """An option (keyword argument) that a function does not take.

    Also a :class:`TypeError`, as Python raises for an unexpected keyword argument.

    Parameters
    ----------
    function
        The function that was called, e.g. ``"fieldplan.plan"``.
    name
        The unknown option.
    known
        The options it does take.
    """

    def __init__(self, function: str, name: str, known: list[str]) -> None:
        super().__init__(function, name, f"unknown option (known: {', '.join(sorted(known))})")


class NotSolvedError(FieldplanError):
    """The solver did not end solved (infeasible, a limit, interrupted, failed).

    Parameters
    ----------
    message
        The one-line reason, as the command line prints it after ``not solved:``.
    plan
        The best iterate, marked with its status (``None`` when no start could be computed,
        e.g. the initializer failed with retries off).
    """

    def __init__(self, message: str, plan: Any = None) -> None:
        self.plan = plan
        super().__init__(message)


class RunFailedError(FieldplanError):
    """No closed-loop run of a plan finished (every run raised an error).

    Parameters
    ----------
    message
        What went wrong, one line per failed run.
    """
