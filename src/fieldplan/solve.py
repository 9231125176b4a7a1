"""Solving the transcribed NLP with CasADi + IPOPT and packaging the result as a Plan.

Data flow: ``Scenario -> Model -> Transcription`` and ``Initializer -> InitialGuess``, both
into :func:`solve_transcription`, which returns an immutable :class:`~fieldplan.plan.Plan`.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TextIO

import casadi as ca
import numpy as np

from .initializers import InitialGuess, get_initializer, states_from_positions
from .model import Model, build_model
from .plan import Plan, SolverStats, Status
from .scenario import Scenario
from .transcription import Transcription, build_transcription

_STATUS = {
    "Solve_Succeeded": Status.SOLVED,
    "Solved_To_Acceptable_Level": Status.SOLVED,
    "Infeasible_Problem_Detected": Status.INFEASIBLE,
    "Maximum_Iterations_Exceeded": Status.ITERATION_LIMIT,
    "Maximum_WallTime_Exceeded": Status.TIME_LIMIT,
    "Maximum_CpuTime_Exceeded": Status.TIME_LIMIT,
    "User_Requested_Stop": Status.INTERRUPTED,
}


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


class IterationCallback(ca.Callback):
    """IPOPT iteration callback: reports progress, keeps the latest iterate, can stop.

    Parameters
    ----------
    nx, ng
        Sizes of the NLP's variables and constraints.
    violation
        ``violation(x, g)``: the largest constraint and bound violation, for the display.
    report
        Called with a :class:`Progress` at every iteration.
    should_stop
        Polled at every iteration; True stops the solve (``User_Requested_Stop``).
    offset, start
        Iteration number and ``perf_counter`` time the display starts from (for solves
        made of several rounds).
    """

    def __init__(
        self,
        nx: int,
        ng: int,
        violation: Callable[[np.ndarray, np.ndarray], float],
        report: Callable[[Progress], None] | None,
        should_stop: Callable[[], bool] | None,
        offset: int = 0,
        start: float | None = None,
    ) -> None:
        ca.Callback.__init__(self)
        self.nx = nx
        self.ng = ng
        self.violation = violation
        self.report = report
        self.should_stop = should_stop
        self.offset = offset
        self.iteration = 0
        self.start = time.perf_counter() if start is None else start
        self.last_x: np.ndarray | None = None
        self.construct("fieldplan_progress", {})

    def get_n_in(self) -> int:
        return ca.nlpsol_n_out()

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return ca.nlpsol_out(i)

    def get_name_out(self, i: int) -> str:
        return "ret"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        name = ca.nlpsol_out(i)
        if name == "f":
            return ca.Sparsity.scalar()
        if name in ("x", "lam_x"):
            return ca.Sparsity.dense(self.nx)
        if name in ("g", "lam_g"):
            return ca.Sparsity.dense(self.ng)
        return ca.Sparsity(0, 0)

    def eval(self, arg: Any) -> list[int]:
        x = np.asarray(arg[0]).ravel()
        g = np.asarray(arg[2]).ravel()
        self.last_x = x.copy()
        if self.report is not None:
            self.report(
                Progress(
                    self.offset + self.iteration,
                    float(arg[1]),
                    self.violation(x, g),
                    time.perf_counter() - self.start,
                )
            )
        self.iteration += 1
        stop = bool(self.should_stop()) if self.should_stop is not None else False
        return [1 if stop else 0]


def make_guess(
    scenario: Scenario,
    model: Model,
    init: str | None = None,
    seed: int | None = None,
) -> InitialGuess:
    """Algorithm 1: positions from the initializer, forces and commands at zero."""
    t0 = time.perf_counter()
    name = init or scenario.plan.init
    seed = scenario.plan.seed if seed is None else seed
    n = scenario.plan.n_knots
    positions = get_initializer(name).positions(scenario, n, seed)
    p = scenario.plan
    horizon = p.horizon if p.horizon is not None else 0.5 * float(p.max_horizon or 1.0)
    states = states_from_positions(positions, horizon)
    m, d, a = scenario.n_objects, scenario.dim, model.actuators.count
    commands = np.zeros((n - 1, a))
    if not model.field.linear_in_command:
        # Algorithm 1 starts the commands at zero; a field that is quadratic in the commands
        # has a zero force *and* a zero derivative there, so the solver could never leave.
        # Small seeded commands break that symmetry.
        vmax = max(abs(model.actuators.lower), abs(model.actuators.upper))
        rng = np.random.default_rng(seed)
        commands = np.clip(rng.uniform(-0.1, 0.1, (n - 1, a)) * vmax,
                           model.actuators.lower, model.actuators.upper)
    return InitialGuess(
        states=states,
        commands=commands,
        forces=np.zeros((n - 1, m, d)),
        horizon=horizon,
        init=name,
        time=time.perf_counter() - t0,
    )


def ipopt_options(scenario: Scenario) -> dict[str, Any]:
    """IPOPT options (MUMPS, exact Hessian) from the scenario's settings."""
    p = scenario.plan
    opts: dict[str, Any] = {
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "print_time": False,
        "ipopt.max_iter": p.max_iter,
        "ipopt.tol": p.tolerance,
        "ipopt.linear_solver": "mumps",
        "ipopt.mu_strategy": "adaptive",
    }
    if p.time_limit is not None:
        opts["ipopt.max_wall_time"] = p.time_limit
    return opts


def solve_transcription(
    tr: Transcription,
    guess: InitialGuess,
    *,
    progress: Callable[[Progress], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    solver_options: dict[str, Any] | None = None,
) -> Plan:
    """Solve the NLP from an initial guess with IPOPT and return the Plan."""
    scenario = tr.scenario
    method_extra: dict[str, Any] = {}
    failed_eval = None
    if tr.solve is not None:  # the method runs its own solve loop
        setup = 0.0
        t1 = time.perf_counter()
        z, rs, iters, method_extra = tr.solve(guess, progress=progress, should_stop=should_stop)
        z = np.asarray(z, dtype=float).ravel()
    else:
        t0 = time.perf_counter()
        cb = IterationCallback(tr.blocks.total, len(tr.lbg), tr.violation, progress, should_stop)
        opts = ipopt_options(scenario)
        opts["iteration_callback"] = cb
        opts.update(solver_options or {})
        solver = ca.nlpsol("fieldplan", "ipopt", tr.nlp, opts)
        setup = time.perf_counter() - t0
        x0 = np.clip(tr.pack(guess.states, guess.commands, guess.forces, guess.horizon),
                     tr.lbx, tr.ubx)
        t1 = time.perf_counter()
        try:
            res = solver(x0=x0, lbx=tr.lbx, ubx=tr.ubx, lbg=tr.lbg, ubg=tr.ubg)
            z = np.asarray(res["x"]).ravel()
            stats = solver.stats()
            rs = str(stats.get("return_status", "unknown"))
            iters = int(stats.get("iter_count", cb.iteration))
        except RuntimeError as exc:  # evaluation errors: keep the last iterate
            failed_eval = str(exc).splitlines()[-1][:200] if str(exc) else "solver error"
            z = cb.last_x if cb.last_x is not None else x0
            rs = "Error_In_Step_Computation"
            iters = cb.iteration
    solve_time = time.perf_counter() - t1
    status = _STATUS.get(rs, Status.FAILED)
    if not np.all(np.isfinite(z)):
        status = Status.FAILED
        rs = rs + " (non-finite values in the iterate)"
        z = np.where(np.isfinite(z), z, 0.0)
    arrays = tr.unpack(z)
    violation = tr.violation(z)
    commands = arrays["commands"]
    horizon = arrays["horizon"]
    n = tr.n_knots
    times = np.linspace(0.0, horizon, n)
    cost = float(np.sum(commands**2))
    if scenario.plan.free_time:
        cost += scenario.plan.time_weight * horizon
    objects = tuple(
        {"radius": o.radius, "mass": o.mass, "effective_mass": o.effective_mass}
        for o in scenario.objects
    )
    extra: dict[str, Any] = {"setup_time": setup, "method_build_time": tr.build_time}
    extra.update({k: v for k, v in tr.options.items() if not k.startswith("_")})
    duals = method_extra.pop("_duals", None)
    extra.update(method_extra)
    if failed_eval:
        extra["error"] = failed_eval
    return Plan(
        status=status,
        cost=cost,
        hold=scenario.plan.hold,
        integrator=scenario.plan.integrator,
        times=times,
        states=arrays["states"],
        # the solver's own force variables where it has them (baseline), so that the
        # independent checker compares them with the field; otherwise F(x[n], v[n])
        forces=arrays.get("force_variables", arrays["forces"]),
        commands=commands,
        actuators=tr.model.actuators.positions,
        objects=objects,
        solver=SolverStats(
            name=f"ipopt/{tr.method}",
            return_status=rs,
            iterations=iters,
            build_time=tr.build_time + setup,
            init_time=guess.time,
            solve_time=solve_time,
            constraint_violation=violation,
            extra=extra,
        ),
        scenario=scenario.to_dict(),
        init=guess.init,
        duals=duals,
    )


def plan_scenario(
    scenario: Scenario,
    *,
    init: str | None = None,
    method: str | None = None,
    seed: int | None = None,
    quiet: bool = True,
    progress: Callable[[Progress], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    guess: InitialGuess | None = None,
) -> Plan:
    """Plan a scenario: build the model and the NLP, initialize, solve.

    Parameters
    ----------
    scenario
        What to plan.
    init, method, seed
        Override the scenario's ``plan.init``, ``plan.method`` and ``plan.seed``.
    quiet
        Print no progress (unless ``progress`` is given).
    progress
        Called at every iteration with a :class:`Progress`.
    should_stop
        Polled at every iteration; returning True stops the solve (status interrupted).
    guess
        An initial guess to start from instead of running the initializer.
    """
    changes: dict[str, Any] = {}
    if init is not None:
        changes["init"] = init
    if method is not None:
        changes["method"] = method
    if seed is not None:
        changes["seed"] = seed
    if changes:
        scenario = scenario.with_plan(**changes)
    if progress is None and not quiet:
        progress = ProgressPrinter()
    model = build_model(scenario)
    tr = build_transcription(scenario, model)
    if guess is None:
        guess = make_guess(scenario, model)
    return solve_transcription(tr, guess, progress=progress, should_stop=should_stop)


def nan_to_none(x: float) -> float | None:
    """``None`` for a non-finite float (for tables)."""
    return x if math.isfinite(x) else None
