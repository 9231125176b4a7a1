"""Disturbances of the simulated plant, the things replanning is for.

Three kinds, each written as one spec string (``fieldplan track --disturb SPEC``)::

    kick:object=K,t=T,dv=[vx,vy]       the velocity of object K jumps by dv at time T (m/s)
    stick:object=K,t0=A,t1=B           object K does not move from A to B (s)
    drift:object=K,force=[Fx,Fy]       a constant force on object K the model does not know (N)

A 3D platform takes three components. :func:`parse_disturbance` reads one spec and raises
``ValueError`` with a one-line message naming it; :meth:`Disturbance.to_dict` is what run files
store. :class:`~fieldplan.tracking.platform.SimulatedPlatform` applies them at its fine step.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any

import numpy as np

KINDS = ("kick", "stick", "drift")
_KEYS = {
    "kick": ("object", "t", "dv"),
    "stick": ("object", "t0", "t1"),
    "drift": ("object", "force"),
}
FORMS = {
    "kick": "kick:object=K,t=T,dv=[vx,vy]",
    "stick": "stick:object=K,t0=A,t1=B",
    "drift": "drift:object=K,force=[Fx,Fy]",
}


@dataclass(frozen=True)
class Disturbance:
    """One disturbance (see the module docstring).

    Attributes
    ----------
    kind
        ``"kick"``, ``"stick"`` or ``"drift"``.
    object
        Index of the object it acts on.
    t0, t1
        Time of a kick (``t0 = t1``), interval of a stick, ``0, inf`` for a drift, s.
    vector
        ``dv`` of a kick (m/s) or the force of a drift (N); empty for a stick.
    spec
        The spec string it was read from.
    """

    kind: str
    object: int
    t0: float
    t1: float
    vector: tuple[float, ...]
    spec: str

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON for the run file."""
        d: dict[str, Any] = {"kind": self.kind, "object": self.object, "spec": self.spec}
        if self.kind == "kick":
            d.update(t=self.t0, dv=list(self.vector))
        elif self.kind == "stick":
            d.update(t0=self.t0, t1=self.t1)
        else:
            d.update(force=list(self.vector))
        return d

    def check(self, n_objects: int, dim: int) -> None:
        """``ValueError`` naming the spec when it does not fit the scenario."""
        if not 0 <= self.object < n_objects:
            raise ValueError(
                f"disturbance {self.spec!r}: object {self.object} does not exist "
                f"(the plan has objects 0..{n_objects - 1})"
            )
        if self.vector and len(self.vector) != dim:
            raise ValueError(
                f"disturbance {self.spec!r}: needs {dim} components on a {dim}D platform"
            )


def parse_disturbance(spec: str) -> Disturbance:
    """Read one spec (see the module docstring).

    Raises
    ------
    ValueError
        One line naming the spec and what is wrong with it.
    """
    text = str(spec).strip()

    def bad(problem: str) -> ValueError:
        return ValueError(f"disturbance {text!r}: {problem}")

    kind, sep, rest = text.partition(":")
    kind = kind.strip()
    if not sep or kind not in KINDS:
        raise bad(f"expected one of {'; '.join(FORMS.values())}")
    values: dict[str, str] = {}
    for m in re.finditer(r"\s*([A-Za-z0-9_]+)\s*=\s*(\[[^\]]*\]|[^,\[\]]*)\s*(,|$)", rest):
        values[m.group(1)] = m.group(2).strip()
    consumed = re.sub(r"\s*([A-Za-z0-9_]+)\s*=\s*(\[[^\]]*\]|[^,\[\]]*)\s*(,|$)", "", rest)
    if consumed.strip():
        raise bad(f"cannot read {consumed.strip()!r}; the form is {FORMS[kind]}")
    need = _KEYS[kind]
    for key in values:
        if key not in need:
            raise bad(f"unknown key {key!r}; the form is {FORMS[kind]}")
    for key in need:
        if key not in values:
            raise bad(f"missing {key}=; the form is {FORMS[kind]}")
    try:
        obj = int(values["object"])
    except ValueError:
        raise bad(f"object={values['object']!r} is not a whole number") from None
    if obj < 0:
        raise bad("object must be >= 0")
    if kind == "kick":
        t = _number(values["t"], "t", bad)
        if t < 0:
            raise bad("t must be >= 0")
        return Disturbance(kind, obj, t, t, _vector(values["dv"], "dv", bad), text)
    if kind == "stick":
        a, b = _number(values["t0"], "t0", bad), _number(values["t1"], "t1", bad)
        if not 0 <= a < b:
            raise bad("needs 0 <= t0 < t1")
        return Disturbance(kind, obj, a, b, (), text)
    return Disturbance(kind, obj, 0.0, math.inf, _vector(values["force"], "force", bad), text)


def _number(text: str, key: str, bad: Any) -> float:
    try:
        v = float(text)
    except ValueError:
        raise bad(f"{key}={text!r} is not a number") from None
    if not math.isfinite(v):
        raise bad(f"{key} must be finite")
    return v


def _vector(text: str, key: str, bad: Any) -> tuple[float, ...]:
    if not (text.startswith("[") and text.endswith("]")):
        raise bad(f"{key}={text!r} must be a list like [0.0, 0.1]")
    parts = [p.strip() for p in text[1:-1].split(",")]
    if len(parts) not in (2, 3) or not all(parts):
        raise bad(f"{key} needs 2 or 3 numbers")
    return tuple(_number(p, key, bad) for p in parts)


def parse_disturbances(specs: tuple[str, ...] | list[str]) -> tuple[Disturbance, ...]:
    """Every spec read (the first bad one raises)."""
    return tuple(parse_disturbance(s) for s in specs)


class DisturbanceState:
    """Applies disturbances to a plant state at its fine step.

    Parameters
    ----------
    disturbances
        What to apply.
    n_objects, dim
        ``M`` and ``D`` of the plant.
    """

    def __init__(self, disturbances: tuple[Disturbance, ...], n_objects: int, dim: int) -> None:
        for d in disturbances:
            d.check(n_objects, dim)
        self.items = disturbances
        self.drift = np.zeros((n_objects, dim))
        for d in disturbances:
            if d.kind == "drift":
                self.drift[d.object] += np.asarray(d.vector)
        self.has_drift = bool(np.any(self.drift))
        self._frozen: dict[int, np.ndarray] = {}
        self._fired: set[int] = set()

    def before_step(self, state: np.ndarray, t_now: float) -> None:
        """Remember where a stick that is active at ``t_now`` holds its object."""
        eps = 1e-9
        for i, d in enumerate(self.items):
            if d.kind == "stick" and i not in self._frozen and d.t0 - eps <= t_now < d.t1 - eps:
                self._frozen[i] = state[d.object, 0::2].copy()

    def after_step(self, state: np.ndarray, t_now: float) -> None:
        """Kicks due by ``t_now`` (each once) and sticks active at ``t_now``, in place on
        the interleaved state ``(M, 2D)``."""
        eps = 1e-9
        for i, d in enumerate(self.items):
            if d.kind == "kick":
                if i not in self._fired and d.t0 <= t_now + eps:
                    self._fired.add(i)
                    state[d.object, 1::2] += np.asarray(d.vector)
            elif d.kind == "stick" and d.t0 - eps <= t_now < d.t1 - eps:
                if i not in self._frozen:
                    self._frozen[i] = state[d.object, 0::2].copy()
                state[d.object, 0::2] = self._frozen[i]
                state[d.object, 1::2] = 0.0
