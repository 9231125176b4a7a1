"""Exceptions that the command line turns into one-line messages."""

from __future__ import annotations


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
