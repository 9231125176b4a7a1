"""Typed access to a parsed TOML document, with one-line errors naming file and key.

Used by :mod:`fieldplan.scenario`; every failure is an
:class:`~fieldplan.errors.InputError` ``(source, key, problem)``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from .errors import InputError


class Reader:
    """Typed access to a parsed TOML document with one-line errors."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, key: str | None, problem: str) -> InputError:
        return InputError(self.source, key, problem)

    def known(self, table: Mapping[str, Any], prefix: str, allowed: set[str]) -> None:
        for key in table:
            if key not in allowed:
                shown = key if key.isprintable() else repr(key)
                full = f"{prefix}.{shown}" if prefix else shown
                raise self.fail(full, f"unknown key (allowed here: {', '.join(sorted(allowed))})")

    def table(self, doc: Mapping[str, Any], key: str, required: bool) -> Mapping[str, Any]:
        if key not in doc:
            if required:
                raise self.fail(key, f"missing table [{key}]")
            return {}
        value = doc[key]
        if not isinstance(value, Mapping):
            raise self.fail(key, f"must be a table [{key}], not {kind_of(value)}")
        return value

    def get(
        self,
        table: Mapping[str, Any],
        key: str,
        kind: type | tuple[type, ...],
        *,
        default: Any = ...,
        fallback: Mapping[str, Any] | None = None,
    ) -> Any:
        short = key.rsplit(".", 1)[-1]
        if short in table:
            value = table[short]
        elif fallback is not None and short in fallback:
            value = fallback[short]
        elif default is ...:
            raise self.fail(key, "missing key")
        else:
            return default
        return self.check_type(key, value, kind)

    def check_type(self, key: str, value: Any, kind: type | tuple[type, ...]) -> Any:
        if kind is float:
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise self.fail(key, f"must be a number, not {kind_of(value)}")
            try:
                value = float(value)
            except OverflowError:
                raise self.fail(key, "is too large a number") from None
            if not math.isfinite(value) or abs(value) > 1e100:
                raise self.fail(key, "must be a finite number")
            return value
        if kind is int:
            if isinstance(value, bool) or not isinstance(value, int):
                raise self.fail(key, f"must be an integer, not {kind_of(value)}")
            if abs(value) > 10**15:
                raise self.fail(key, "is too large an integer")
            return value
        if kind is bool:
            if not isinstance(value, bool):
                raise self.fail(key, f"must be true or false, not {kind_of(value)}")
            return value
        if kind is str:
            if not isinstance(value, str):
                raise self.fail(key, f"must be a string, not {kind_of(value)}")
            return value
        return value

    def vector(
        self,
        table: Mapping[str, Any],
        key: str,
        length: int | Sequence[int],
        *,
        default: Any = ...,
        fallback: Mapping[str, Any] | None = None,
        kind: type = float,
    ) -> tuple[Any, ...]:
        value = self.get(table, key, object, default=default, fallback=fallback)
        if value is default and default is not ...:
            return default
        lengths = (length,) if isinstance(length, int) else tuple(length)
        if not isinstance(value, list) or len(value) not in lengths:
            want = " or ".join(str(n) for n in lengths)
            raise self.fail(key, f"must be a list of {want} numbers, not {kind_of(value)}")
        return tuple(self.check_type(f"{key}[{i}]", v, kind) for i, v in enumerate(value))

    def positive(self, key: str, value: float) -> float:
        if not value > 0:
            raise self.fail(key, f"must be positive, got {value:g}")
        return value


def kind_of(value: Any) -> str:
    """How a value reads in a message: 'a number', 'the string 'x'', 'a list of 3'."""
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int):
        return "an integer"
    if isinstance(value, float):
        return "a number"
    if isinstance(value, str):
        return f"the string {value!r}"
    if isinstance(value, list):
        return f"a list of {len(value)}"
    if isinstance(value, Mapping):
        return "a table"
    return type(value).__name__
