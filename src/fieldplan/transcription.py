"""Transcription of the planning problem into a nonlinear program: paper eq. (14).

The decision vector is made of named blocks, all in scaled units (see :class:`Scaling`):

- ``X``: states ``(N, M, 2D)``, divided by ``(s_p, s_v)`` per axis;
- ``U``: forces ``(N-1, M, D)``, divided by ``s_u[j]`` per object (kept as variables, as in
  eq. 14, only in the ``baseline`` method);
- ``V``: commands ``(N-1, A)``, unscaled;
- ``T``: the horizon, s (only with a free final time).

Constraint groups (each row labelled, for diagnostics): ``dynamics`` (eq. 12: RK4 or Euler),
``force`` (eq. 3/20, baseline only), ``collision`` (eq. 24, scaled by the squared distance),
``goal`` (a disc goal). State bounds (eq. 17), command bounds, the initial state and a point
goal are variable bounds.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from .model import Model, discrete_step
from .notation import interleave, pair_indices
from .scenario import Scenario


@dataclass(frozen=True)
class Scaling:
    """Units the NLP works in.

    Attributes
    ----------
    position
        ``s_p``, m (the actuator pitch).
    velocity
        ``s_v``, m/s.
    force
        ``(M,)`` ``s_u``, N: the peak force one actuator at full command exerts on each object.
    """

    position: float
    velocity: float
    force: np.ndarray

    def state_scale(self, dim: int) -> np.ndarray:
        """``(2D,)`` scale of one object's state."""
        return np.tile([self.position, self.velocity], dim)


def default_scaling(scenario: Scenario, model: Model | None = None) -> Scaling:
    """Scaling from the platform: positions in pitches, velocities in pitches per 0.1 s,
    forces in units of the peak force of one actuator (``ForceField.force_scale``)."""
    from .model import build_model

    s_p = scenario.platform.pitch
    model = model or build_model(scenario)
    f = [model.field.force_scale(j) for j in range(scenario.n_objects)]
    return Scaling(position=s_p, velocity=s_p / 0.1, force=np.array(f))


@dataclass
class _Blocks:
    """Offsets of the named blocks in the decision vector."""

    sizes: dict[str, int] = field(default_factory=dict)
    offsets: dict[str, int] = field(default_factory=dict)
    total: int = 0

    def add(self, name: str, size: int) -> slice:
        self.offsets[name] = self.total
        self.sizes[name] = size
        self.total += size
        return self.slice(name)

    def slice(self, name: str) -> slice:
        o = self.offsets[name]
        return slice(o, o + self.sizes[name])


@dataclass
class Transcription:
    """An NLP ready for ``casadi.nlpsol``, with the map back to plan arrays.

    Attributes
    ----------
    nlp
        ``{"x", "f", "g"}`` CasADi expressions (or ``{"x", "f", "g"}`` for ``nlpsol``).
    lbx, ubx, lbg, ubg
        Bounds.
    labels
        One ``(group, n, objects)`` label per constraint row.
    method
        ``"baseline"`` or ``"fast"``.
    build_time
        Wall time spent building, s.
    """

    scenario: Scenario
    model: Model
    scaling: Scaling
    blocks: _Blocks
    nlp: dict[str, Any]
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    labels: list[tuple[str, int, tuple[int, ...]]]
    method: str
    n_knots: int
    forces_as_variables: bool
    build_time: float = 0.0
    pairs: list[tuple[int, int]] = field(default_factory=list)
    options: dict[str, Any] = field(default_factory=dict)
    #: Optional own solve loop of a method: ``solve(guess, progress, should_stop) ->
    #: (z, return_status, iterations, extra)``; without it the NLP goes to ``nlpsol``.
    solve: Callable[..., tuple[np.ndarray, str, int, dict[str, Any]]] | None = None

    # --------------------------------------------------------------- packing

    @property
    def dims(self) -> tuple[int, int, int, int]:
        """``(N, M, D, A)``."""
        return (
            self.n_knots,
            self.scenario.n_objects,
            self.scenario.dim,
            self.model.actuators.count,
        )

    def pack(
        self,
        states: np.ndarray,
        commands: np.ndarray,
        forces: np.ndarray | None = None,
        horizon: float | None = None,
    ) -> np.ndarray:
        """Decision vector from plan arrays in SI units."""
        n, m, d, a = self.dims
        z = np.zeros(self.blocks.total)
        xs = self.scaling.state_scale(d)
        z[self.blocks.slice("X")] = (np.asarray(states) / xs).ravel()
        z[self.blocks.slice("V")] = np.asarray(commands).ravel()
        if self.forces_as_variables:
            f = np.zeros((n - 1, m, d)) if forces is None else np.asarray(forces)
            z[self.blocks.slice("U")] = (f / self.scaling.force[None, :, None]).ravel()
        if "T" in self.blocks.offsets:
            z[self.blocks.slice("T")] = horizon if horizon is not None else self.ubx[-1] / 2
        return z

    def unpack(self, z: np.ndarray) -> dict[str, Any]:
        """Plan arrays in SI units from a decision vector: states, commands, forces, horizon."""
        n, m, d, a = self.dims
        z = np.asarray(z, dtype=float).ravel()
        states = z[self.blocks.slice("X")].reshape(n, m, 2 * d) * self.scaling.state_scale(d)
        commands = z[self.blocks.slice("V")].reshape(n - 1, a)
        horizon = (
            float(z[self.blocks.slice("T")][0])
            if "T" in self.blocks.offsets
            else float(self.scenario.plan.horizon)  # type: ignore[arg-type]
        )
        forces = self.model_forces(states, commands)
        out = {"states": states, "commands": commands, "forces": forces, "horizon": horizon}
        if self.forces_as_variables:
            out["force_variables"] = (
                z[self.blocks.slice("U")].reshape(n - 1, m, d) * (self.scaling.force[None, :, None])
            )
        return out

    def model_forces(self, states: np.ndarray, commands: np.ndarray) -> np.ndarray:
        """``(N-1, M, D)`` forces ``F(x[n], v[n])`` at the knots."""
        n, m, d, a = self.dims
        pos = states[:-1, :, 0::2]
        out = np.empty((n - 1, m, d))
        field_ = self.model.field
        batched = getattr(field_, "all_gains", None) if field_.linear_in_command else None
        for k in range(n - 1):
            if batched is not None:
                out[k] = np.einsum("mad,a->md", batched(pos[k]), commands[k])
            else:
                for j in range(m):
                    out[k, j] = field_.force(j, pos[k, j], commands[k])
        return out

    def violation(self, z: np.ndarray, g: np.ndarray | None = None) -> float:
        """Largest violation of constraints and bounds at ``z``, in the NLP's scaling."""
        if g is None:
            g = np.asarray(self.g_function(z)).ravel()
        worst = 0.0
        if len(g):
            worst = max(worst, float(np.max(np.maximum(self.lbg - g, g - self.ubg))))
        worst = max(worst, float(np.max(np.maximum(self.lbx - z, z - self.ubx))))
        return max(worst, 0.0)

    def g_function(self, z: np.ndarray) -> np.ndarray:
        """Constraint values at ``z``."""
        if "_gfun" not in self.options:
            self.options["_gfun"] = ca.Function("g", [self.nlp["x"]], [self.nlp["g"]])
        return np.asarray(self.options["_gfun"](z)).ravel()


def _state_bounds(scenario: Scenario, scaling: Scaling, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``(N, M, 2D)`` scaled bounds of the states: workspace (eq. 17), start, point goal."""
    m, d = scenario.n_objects, scenario.dim
    lo_c, hi_c = scenario.center_bounds()
    lo = np.full((n, m, 2 * d), -np.inf)
    hi = np.full((n, m, 2 * d), np.inf)
    lo[:, :, 0::2] = lo_c[None]
    hi[:, :, 0::2] = hi_c[None]
    x0 = interleave(scenario.starts(), np.array([o.start_velocity for o in scenario.objects]))
    lo[0] = hi[0] = x0
    for j, o in enumerate(scenario.objects):
        lo[-1, j, 1::2] = hi[-1, j, 1::2] = o.goal_velocity
        if o.goal_tolerance == 0.0:
            lo[-1, j, 0::2] = hi[-1, j, 0::2] = o.goal
    xs = scaling.state_scale(d)
    return lo / xs, hi / xs


def build_baseline(
    scenario: Scenario, model: Model, scaling: Scaling | None = None
) -> Transcription:
    """Eq. (14) as written: forces as variables, ``u = F(x, v)`` as equality constraints,
    every pair constrained at every knot, all in one SX expression graph."""
    t0 = time.perf_counter()
    scaling = scaling or default_scaling(scenario, model)
    p = scenario.plan
    n, m, d, a = p.n_knots, scenario.n_objects, scenario.dim, model.actuators.count
    blocks = _Blocks()
    blocks.add("X", n * m * 2 * d)
    blocks.add("U", (n - 1) * m * d)
    blocks.add("V", (n - 1) * a)
    if p.free_time:
        blocks.add("T", 1)
    z = ca.SX.sym("z", blocks.total)
    xs = ca.DM(scaling.state_scale(d))
    X = [
        [z[blocks.offsets["X"] + (k * m + j) * 2 * d + np.arange(2 * d)] for j in range(m)]
        for k in range(n)
    ]
    U = [
        [z[blocks.offsets["U"] + (k * m + j) * d + np.arange(d)] for j in range(m)]
        for k in range(n - 1)
    ]
    V = [z[blocks.offsets["V"] + k * a + np.arange(a)] for k in range(n - 1)]
    if p.free_time:
        horizon = z[blocks.offsets["T"]]
        h = horizon / (n - 1)
    else:
        horizon = p.horizon
        h = p.sample_time

    # per-object Functions for the force (eq. 20) and the discrete step (eq. 12)
    ps = ca.SX.sym("p", d)
    vs = ca.SX.sym("v", a)
    xsym = ca.SX.sym("x", 2 * d)
    us = ca.SX.sym("u", d)
    hs = ca.SX.sym("h")
    force_fn, step_fn = [], []
    for j in range(m):
        fj = model.field.force_sym(j, ps, vs)
        force_fn.append(ca.Function(f"F{j}", [ps, vs], [fj]))
        body = model.bodies[j]
        if p.hold == "force":
            nxt = discrete_step(lambda s, body=body: body.derivative(s, us), xsym, hs, p.integrator)
            step_fn.append(ca.Function(f"f{j}", [xsym, us, hs], [nxt]))
        else:

            def rhs(s: Any, j: int = j, body: Any = body) -> Any:
                return body.derivative(s, model.field.force_sym(j, s[0::2], vs))

            nxt = discrete_step(rhs, xsym, hs, p.integrator)
            step_fn.append(ca.Function(f"f{j}", [xsym, vs, hs], [nxt]))

    g: list[Any] = []
    lbg: list[float] = []
    ubg: list[float] = []
    labels: list[tuple[str, int, tuple[int, ...]]] = []

    def add(expr: Any, lo: float, hi: float, label: tuple[str, int, tuple[int, ...]]) -> None:
        k = expr.numel()
        g.append(expr)
        lbg.extend([lo] * k)
        ubg.extend([hi] * k)
        labels.extend([label] * k)

    pairs = pair_indices(m)
    for k in range(n - 1):
        for j in range(m):
            x_si = X[k][j] * xs
            u_si = U[k][j] * scaling.force[j]
            inp = u_si if p.hold == "force" else V[k]
            nxt = step_fn[j](x_si, inp, h)
            add(X[k + 1][j] - nxt / xs, 0.0, 0.0, ("dynamics", k, (j,)))
            f_model = force_fn[j](X[k][j][0::2] * scaling.position, V[k])
            add(U[k][j] - f_model / scaling.force[j], 0.0, 0.0, ("force", k, (j,)))
    for k in range(1, n):
        for kk, ll in pairs:
            dmin = scenario.objects[kk].radius + scenario.objects[ll].radius + p.safety_margin
            diff = (X[k][kk][0::2] - X[k][ll][0::2]) * scaling.position
            add(ca.sumsqr(diff) / dmin**2 - 1.0, 0.0, math.inf, ("collision", k, (kk, ll)))
    for k in range(1, n):
        for j in range(m):
            pos = X[k][j][0::2] * scaling.position
            for i, ob in enumerate(scenario.obstacles):
                add(obstacle_constraint(ob, pos, scenario.objects[j].radius + p.safety_margin),
                    0.0, math.inf, ("obstacle", k, (j, i)))
    for j, o in enumerate(scenario.objects):
        if o.goal_tolerance > 0:
            diff = X[n - 1][j][0::2] * scaling.position - ca.DM(o.goal)
            add(ca.sumsqr(diff) / o.goal_tolerance**2, -math.inf, 1.0, ("goal", n - 1, (j,)))

    cost = ca.sumsqr(z[blocks.slice("V")])
    if p.free_time:
        cost = cost + p.time_weight * horizon

    lbx, ubx = _variable_bounds(scenario, model, scaling, blocks, n)
    tr = Transcription(
        scenario=scenario,
        model=model,
        scaling=scaling,
        blocks=blocks,
        nlp={"x": z, "f": cost, "g": ca.vertcat(*g)},
        lbx=lbx,
        ubx=ubx,
        lbg=np.array(lbg),
        ubg=np.array(ubg),
        labels=labels,
        method="baseline",
        n_knots=n,
        forces_as_variables=True,
        pairs=pairs,
    )
    tr.build_time = time.perf_counter() - t0
    return tr


#: Exponent of the smooth super-ellipsoid that stands for a box obstacle.
BOX_EXPONENT = 8


def obstacle_constraint(obstacle: Any, position: Any, clearance: float) -> Any:
    """A smooth expression that is ``>= 0`` when an object of the given clearance (its
    radius plus the margin) centered at ``position`` keeps clear of the obstacle.

    A disc (sphere): ``|p - c|^2 / (R + clearance)^2 - 1``. A box: outside the
    super-ellipsoid ``sum_i ((p_i - c_i) / a_i)^8 = 1`` with ``a_i = (h_i + clearance)
    D^(1/8)``, which contains the box grown by the clearance (its corners lie on it), so
    the constraint is conservative near the corners and exact at the faces' centers.
    """
    if obstacle.shape == "disc":
        diff = position - ca.DM(obstacle.center)
        return ca.sumsqr(diff) / (obstacle.radius + clearance) ** 2 - 1.0
    lo = np.asarray(obstacle.lower)
    hi = np.asarray(obstacle.upper)
    c = (lo + hi) / 2
    dim = len(lo)
    a = ((hi - lo) / 2 + clearance) * dim ** (1.0 / BOX_EXPONENT)
    terms = [((position[i] - c[i]) / a[i]) ** BOX_EXPONENT for i in range(dim)]
    return sum(terms[1:], terms[0]) - 1.0


def fast_supports(scenario: Scenario) -> str | None:
    """Why the fast method cannot take a scenario (None when it can)."""
    if scenario.field.model != "monopole":
        return f"field model {scenario.field.model!r}"
    bodies = {o.body for o in scenario.objects} - {"rolling", "point"}
    if bodies:
        return f"{', '.join(sorted(bodies))} bodies"
    if scenario.obstacles:
        return "obstacles"
    return None


def _variable_bounds(
    scenario: Scenario, model: Model, scaling: Scaling, blocks: _Blocks, n: int
) -> tuple[np.ndarray, np.ndarray]:
    lbx = np.full(blocks.total, -np.inf)
    ubx = np.full(blocks.total, np.inf)
    lo, hi = _state_bounds(scenario, scaling, n)
    lbx[blocks.slice("X")] = lo.ravel()
    ubx[blocks.slice("X")] = hi.ravel()
    lbx[blocks.slice("V")] = model.actuators.lower
    ubx[blocks.slice("V")] = model.actuators.upper
    p = scenario.plan
    if p.free_time:
        assert p.max_horizon is not None
        lbx[blocks.slice("T")] = max(p.max_horizon * 1e-3, 1e-6)
        ubx[blocks.slice("T")] = p.max_horizon
    return lbx, ubx


def build_transcription(
    scenario: Scenario, model: Model, method: str | None = None
) -> Transcription:
    """Build the NLP for ``method`` (default: the scenario's ``plan.method``)."""
    method = method or scenario.plan.method
    if method == "baseline":
        return build_baseline(scenario, model)
    if method == "fast":
        reason = fast_supports(scenario)
        if reason is not None:  # the fast formulation exploits what these lack
            tr = build_baseline(scenario, model)
            tr.options["fallback"] = f"the fast method does not handle {reason} yet: baseline"
            return tr
        from .fast import build_fast

        return build_fast(scenario, model)
    raise ValueError(f"unknown method {method!r}")
