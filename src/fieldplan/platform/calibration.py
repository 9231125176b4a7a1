"""The field's constants, a viscous damping and a rolling resistance from a recorded run
(nonlinear least squares).

Model of object ``j`` (paper eqs. 15, 19-20, plus damping and rolling resistance)::

    m_e,j p'' = sum_a v_a G_a(p; c_j, b_j) - d p' - C_rr m_j g p' / |p'|

(the last term smoothed under :data:`ROLLING_SPEED`)

fitted to the recorded commands ``v`` and camera positions by **multiple shooting**: the run
is cut into windows of ``window`` samples; each window of each object starts from an initial
position and velocity, is integrated with RK4 under the recorded commands (held over a
sample), and its positions are compared with the camera's, ``delay`` samples later. The
unknowns are ``c_j = c0 (1 + gamma_j)``, ``b_j = b0 (1 + beta_j)`` (one pair per object, or
one for all), ``d >= 0``, ``C_rr >= 0`` and the window states. First every window's state is free
(``scipy.optimize.least_squares``: trust region, finite-difference Jacobian with its sparsity
given), over windows of ``window`` samples (20), then again over windows twice as long in
turn up to ``longest`` (80), each fit started from the one before (its constants, and its
states at the new windows' starts: :func:`window_lengths`, :func:`_window_states`). Last the
longest windows are **joined**: each window starts where the one before it ends (the
continuity conditions of multiple shooting), so that each object's run is one simulated
trajectory with one free initial state (:func:`_fit_joined`, a condensed Gauss-Newton;
windows that do not follow each other, around samples with no valid position, start a new
trajectory). Samples with no valid position (lost, occluded, after a stop) are left out.

**Why the windows are joined.** With every window's state free, closed-loop runs gave c too
high: on the eight-ball run of ``benchmarks/bench_calibration.py`` (c +5 %, b +2 %, damping
0.01 N s/m, rolling 0.002, 0.2 mm camera noise, one sample of delay), seeds 0-3, +0.45,
+1.22, +2.37, +0.45 % of the truth over 80-sample windows. Measured on those runs: the same
recorded commands and true trajectories with fresh camera noise (independent of what the
controller saw) gave +0.06, -0.19, +0.36, +0.21 %; on runs without rolling resistance the
fit with the window states held at the plant's true states gave c within 0.04 % (seeds
0-3) where the free states gave +0.8 to +2.7 %. So the bias needs both the noise that went
through the controller into the commands and window states fitted to that same noise: a
window's fitted state absorbs part of the noise, and the later commands of the window
answered that noise. The camera's delay is not it by itself: with no delay and the
controller's one-sample delay compensation on, seeds 0-3 gave +0.15 to +2.89 %; with
neither, seed 2 gave +0.20 %. The compensation's predictor makes the controller answer the
noise harder (seed 2: the noise changes the commanded forces by 4.2 mN rms, alternating in
sign from one sample to the next, lag-1 correlation -0.69; without it 2.9 mN, +0.29; the
plan's own forces are 1.2 mN rms). With the windows joined, each window's start is fixed by
the samples before it and the constants, and seed 2 comes out at +0.31 % (b -0.07 %).
Windows of 120 or 160 samples with free states do not fit from the 80-sample fit (a
simulation over 1.2 s from one state drifts off: residuals of 3-8 mm), hence the free
80-sample windows before joining them. The rolling resistance is fitted because a joined
trajectory carries what the model lacks over the whole run: without it the joined fit gave
c -1.54 % (seed 1) and a spread of 0.9 % over eight seeds; with it seed 1 gives +0.10 % and
C_rr 0.00210 for the plant's 0.002 (the viscous damping had taken up part of it: 0.0107
fitted for 0.0100). Seeds 0-7 with both: c +0.04 % of the truth on average (spread 0.18 %,
worst +0.36 %), b within 0.04 %.

The uncertainty is the usual linearization: ``cov = s^2 (J^T J)^-1`` with
``s^2 = |r|^2 / (n - p)``, from the Jacobian at the solution (of the joined fit: the
constants and each trajectory's first state). It leaves out what the model does not have
(stiction at rest, the smoothing of the rolling resistance). With
``per_object = "auto"`` one pair per object is kept only when every object's relative
standard deviation of ``c`` and ``b`` is under :data:`IDENTIFIABLE` (else one pair for all).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..errors import InputError
from ..model import ActuatorArray, MonopoleField, build_model
from ..scenario import Scenario

#: Relative standard deviation under which a per-object constant counts as identified.
IDENTIFIABLE = 0.01
#: Most residual evaluations of one fit (one window length).
MAX_NFEV = 200
#: Most Gauss-Newton steps of the fit with the windows joined.
MAX_JOINED_ITER = 30
#: Gravity for the rolling resistance ``C_rr m g``, m/s^2 (the simulated plant's default).
GRAVITY = 9.81
#: Speed under which the fitted rolling resistance fades out, m/s: the force is
#: ``C_rr m g v / sqrt(|v|^2 + ROLLING_SPEED^2)`` (a smooth stand-in for the plant's stop at
#: zero speed; speeds in a run are tens of mm/s, the noise's jitter a few).
ROLLING_SPEED = 1e-3


@dataclass(frozen=True)
class RecordedRun:
    """What a calibration needs of a run: ``measured (N, M, D)`` (NaN: not seen),
    ``commands (N-1, A)`` (NaN: not sent), the sample time and the camera delay."""

    measured: np.ndarray
    commands: np.ndarray
    sample_time: float
    delay: int


def recorded_run(doc: Any, source: str, delay: int | None = None) -> RecordedRun:
    """Read a ``fieldplan execute`` (``fieldplan.execution/1``) or ``fieldplan track``
    (``fieldplan.run/1``) run file's content; ``InputError`` when it is neither."""
    if not isinstance(doc, dict) or doc.get("format") not in (
        "fieldplan.execution/1",
        "fieldplan.run/1",
    ):
        raise InputError(source, "format", "not a fieldplan run (execute or track) file")
    try:
        meas = np.array(doc["measured"], dtype=float)
        cmds = np.array(doc["commands"], dtype=float)
        settings = doc.get("settings", {})
        if doc["format"] == "fieldplan.execution/1":
            ts = float(doc["sample_time"])
            d = int(settings.get("controller", {}).get("delay_compensation", 0))
        else:
            times = np.asarray(doc["times"], dtype=float)
            ts = float(times[1] - times[0])
            d = int(settings.get("plant", {}).get("delay", 0))
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise InputError(source, None, f"cannot read its arrays ({exc})") from None
    if meas.ndim != 3 or cmds.ndim != 2 or len(cmds) != len(meas) - 1:
        raise InputError(source, "measured", "shapes of measured and commands do not match")
    return RecordedRun(meas, cmds, ts, d if delay is None else int(delay))


@dataclass(frozen=True)
class Calibration:
    """A fitted model.

    Attributes
    ----------
    c, b
        ``(M,)`` fitted constants (equal entries when one pair was fitted for all).
    c_std, b_std
        ``(M,)`` their standard deviations.
    damping, damping_std
        Viscous damping, N s/m, and its standard deviation.
    rolling, rolling_std
        Rolling resistance coefficient ``C_rr`` (force ``C_rr m g`` against the motion) and
        its standard deviation.
    per_object
        Whether one pair per object was fitted.
    rms
        RMS position residual, m; ``residuals_p99`` its 99th percentile of absolute values.
    nominal_c, nominal_b
        ``(M,)`` the scenario's constants.
    samples
        Position samples used.
    cost, nfev, status
        ``least_squares``' final cost, evaluations and status (of the last fit).
    windows
        The shooting window lengths fitted in turn, samples.
    """

    c: np.ndarray
    b: np.ndarray
    c_std: np.ndarray
    b_std: np.ndarray
    damping: float
    damping_std: float
    per_object: bool
    rms: float
    residuals_p99: float
    nominal_c: np.ndarray
    nominal_b: np.ndarray
    samples: int
    cost: float
    nfev: int
    status: int
    windows: tuple[int, ...] = ()
    joined: bool = False
    rolling: float = 0.0
    rolling_std: float = 0.0

    def report(self) -> str:
        """A table of the fit."""
        lines = [
            f"{'object':>6} {'c':>12} {'vs nominal':>10} {'+-':>7} {'b mm':>8} {'vs nominal':>10}"
            f" {'+-':>7}"
        ]
        for j in range(len(self.c)):
            lines.append(
                f"{j:>6} {self.c[j]:12.5e} {100 * (self.c[j] / self.nominal_c[j] - 1):+9.2f}% "
                f"{100 * self.c_std[j] / self.c[j]:6.2f}% {1e3 * self.b[j]:8.3f} "
                f"{100 * (self.b[j] / self.nominal_b[j] - 1):+9.2f}% "
                f"{100 * self.b_std[j] / self.b[j]:6.2f}%"
            )
        lines.append(
            f"damping {self.damping:.5f} +- {self.damping_std:.5f} N s/m; rolling resistance "
            f"{self.rolling:.5f} +- {self.rolling_std:.5f}; "
            f"{'one c, b per object' if self.per_object else 'one c, b for all objects'}; "
            f"residual RMS {1e3 * self.rms:.3f} mm, p99 {1e3 * self.residuals_p99:.3f} mm over "
            f"{self.samples} positions; {self.nfev} evaluations"
            + (f"; shooting windows of {', '.join(map(str, self.windows))} samples in turn"
               if self.windows else "")
            + ("; then the windows joined (one trajectory per object)" if self.joined else "")
        )
        return "\n".join(lines)

    def header(self, source: str) -> str:
        """Comment lines for the calibrated scenario file."""
        return (
            f"calibrated by fieldplan calibrate from {source}\n"
            f"viscous damping {self.damping:.6f} +- {self.damping_std:.6f} N s/m (not part of "
            "the scenario: the tracker's observer handles it)\n"
            f"rolling resistance C_rr {self.rolling:.6f} +- {self.rolling_std:.6f} (not part "
            "of the scenario either)\n"
            f"position residual RMS {1e3 * self.rms:.4f} mm over {self.samples} positions"
        )


def calibrated_document(scenario: Scenario, fit: Calibration) -> dict[str, Any]:
    """The scenario as a plain document with the fitted ``c`` and ``b``."""
    doc = scenario.to_dict()
    if fit.per_object:
        for j, obj in enumerate(doc["objects"]):
            obj["c"] = float(fit.c[j])
            obj["b"] = float(fit.b[j])
    else:
        doc["field"]["c"] = float(fit.c[0])
        doc["field"]["b"] = float(fit.b[0])
        for obj in doc["objects"]:
            obj.pop("c", None)
            obj.pop("b", None)
    return doc


class _Problem:
    """The multiple-shooting residuals of one calibration.

    ``B`` windows of ``W`` samples; ``D`` the dimension, ``A`` the actuator count.
    """

    actuators: ActuatorArray
    _coils: np.ndarray  # (D, A) actuator positions
    c0: np.ndarray  # (M,) nominal c
    b0: np.ndarray  # (M,) nominal b
    me: np.ndarray  # (M,) effective masses
    mass: np.ndarray  # (M,) masses
    ts: float
    per_object: bool
    starts: np.ndarray  # (B,) first sample of each window
    objs: np.ndarray  # (B,) object of each window
    window: int
    target: np.ndarray  # (B, W+1, D) camera positions (0 where not seen)
    mask: np.ndarray  # (B, W+1) where a position was seen
    v: np.ndarray  # (B, W, A) commands
    n_groups: int
    n_phys: int
    dim: int
    x0: np.ndarray  # (B * 2D,) initial window states

    def __init__(
        self,
        run: RecordedRun,
        scenario: Scenario,
        per_object: bool,
        window: int,
        init: dict[tuple[int, int], np.ndarray] | None = None,
    ) -> None:
        model = build_model(scenario)
        field = model.field
        if not isinstance(field, MonopoleField):
            raise InputError(scenario.source, "field.model", "calibration fits the monopole only")
        self.actuators = field.actuators
        self._coils = np.ascontiguousarray(np.asarray(field.actuators.positions, float).T)
        self.c0 = np.broadcast_to(np.asarray(field.c, float), (scenario.n_objects,)).copy()
        self.b0 = np.broadcast_to(np.asarray(field.b, float), (scenario.n_objects,)).copy()
        self.me = model.effective_masses()
        self.mass = np.array([o.mass for o in scenario.objects], dtype=float)
        self.ts = run.sample_time
        self.per_object = per_object
        meas, cmds, d = run.measured, run.commands, run.delay
        n, m = meas.shape[:2]
        if meas.shape[1] != scenario.n_objects or cmds.shape[1] != self.actuators.count:
            raise InputError(scenario.source, "objects", "the run and the scenario differ in size")
        starts, objs = [], []
        for j in range(m):
            for s in range(0, n - 1 - d - window + 1, window):
                seg = meas[s + d : s + d + window + 1, j]
                ok = np.all(np.isfinite(cmds[s : s + window])) and np.isfinite(seg[0]).all()
                if ok and np.count_nonzero(np.isfinite(seg[:, 0])) > window // 2:
                    starts.append(s)
                    objs.append(j)
        if not starts:
            raise InputError("run", "measured", "no stretch of the run is long enough to fit")
        self.starts, self.objs = np.array(starts), np.array(objs)
        self.window = window
        idx = self.starts[:, None] + np.arange(window + 1)[None, :]
        self.target = meas[idx + d, self.objs[:, None]]  # (B, W+1, D)
        self.mask = np.isfinite(self.target).all(axis=2)
        self.target = np.where(self.mask[..., None], self.target, 0.0)
        self.v = cmds[self.starts[:, None] + np.arange(window)[None, :]]  # (B, W, A)
        self.n_groups = m if per_object else 1
        self.n_phys = 2 * self.n_groups + 2  # gamma, beta per group; damping; rolling
        dim = meas.shape[2]
        self.dim = dim
        # initial window states: the first position, velocity from a difference
        p0 = self.target[:, 0]
        p1 = np.where(self.mask[:, 2:3], self.target[:, 2], p0)
        x0 = np.concatenate([p0, (p1 - p0) / (2 * self.ts)], axis=1)
        if init:  # window states known from a fit over shorter windows
            for k, key in enumerate(zip(self.objs.tolist(), self.starts.tolist(), strict=True)):
                if key in init:
                    x0[k] = init[key]
        self.x0 = x0.ravel()

    def unpack(
        self, theta: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, float, float, np.ndarray]:
        """``c (B,)``, ``b (B,)``, damping, rolling coefficient, window states ``(B, 2D)``."""
        g = self.n_groups
        gamma, beta, damp = theta[:g], theta[g : 2 * g], float(theta[2 * g])
        rolling = float(theta[2 * g + 1])
        states = theta[self.n_phys :].reshape(len(self.starts), 2 * self.dim)
        grp = self.objs if self.per_object else np.zeros_like(self.objs)
        c = self.c0[self.objs] * (1.0 + gamma[grp])
        b = self.b0[self.objs] * (1.0 + beta[grp])
        return c, b, damp, rolling, states

    def simulate(self, theta: np.ndarray) -> np.ndarray:
        """``(B, W+1, D)`` positions of every window."""
        return self.integrate(theta)[0]

    def integrate(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(B, W+1, D)`` positions of every window and ``(B, 2D)`` its state at the end."""
        c, b, damp, rolling, states = self.unpack(theta)
        me = self.me[self.objs][:, None]
        roll = rolling * GRAVITY * self.mass[self.objs][:, None]  # (B, 1) rolling force, N
        v02 = ROLLING_SPEED**2
        dim, ts = self.dim, self.ts
        p, vel = states[:, :dim].copy(), states[:, dim:].copy()
        out = np.empty((len(p), self.window + 1, dim))
        out[:, 0] = p

        coils = self._coils  # (D, A)
        cw = c[:, None, None] * self.v  # (B, W, A): c times the command of every window and step
        b2 = (b * b)[:, None]

        def acc(q: np.ndarray, u: np.ndarray, i: int) -> np.ndarray:
            # eq. (19) summed per axis, without forming the (B, A, D) gains
            d = coils[:, None, :] - q.T[:, :, None]  # (D, B, A)
            r2 = np.einsum("dba,dba->ba", d, d) + b2
            f = np.einsum("dba,ba->bd", d, cw[:, i] / (r2 * r2 * r2))
            f = f - damp * u
            if rolling:
                f = f - roll * u / np.sqrt(np.einsum("bd,bd->b", u, u) + v02)[:, None]
            return f / me

        for i in range(self.window):
            k1p, k1v = vel, acc(p, vel, i)
            k2p, k2v = vel + 0.5 * ts * k1v, acc(p + 0.5 * ts * k1p, vel + 0.5 * ts * k1v, i)
            k3p, k3v = vel + 0.5 * ts * k2v, acc(p + 0.5 * ts * k2p, vel + 0.5 * ts * k2v, i)
            k4p, k4v = vel + ts * k3v, acc(p + ts * k3p, vel + ts * k3v, i)
            p = p + ts / 6 * (k1p + 2 * k2p + 2 * k3p + k4p)
            vel = vel + ts / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
            out[:, i + 1] = p
        return out, np.concatenate([p, vel], axis=1)

    def residuals(self, theta: np.ndarray) -> np.ndarray:
        r = (self.simulate(theta) - self.target) * self.mask[..., None]
        return r.ravel()

    def sparsity(self) -> Any:
        from scipy.sparse import lil_matrix

        nb, w1, dim = self.target.shape
        rows = nb * w1 * dim
        s = lil_matrix((rows, self.n_phys + nb * 2 * dim), dtype=int)
        g = self.n_groups
        for k in range(nb):
            r0, r1 = k * w1 * dim, (k + 1) * w1 * dim
            grp = int(self.objs[k]) if self.per_object else 0
            s[r0:r1, grp] = 1
            s[r0:r1, g + grp] = 1
            s[r0:r1, 2 * g : 2 * g + 2] = 1
            s[r0:r1, self.n_phys + k * 2 * dim : self.n_phys + (k + 1) * 2 * dim] = 1
        return s


def _window_states(
    problem: _Problem, theta: np.ndarray, every: int
) -> dict[tuple[int, int], np.ndarray]:
    """The fitted state of each object at every ``every`` samples: the start of a window, or a
    sample within one (simulated from its start), keyed ``(object, sample)``."""
    states = problem.unpack(theta)[-1]
    dim = problem.dim
    out: dict[tuple[int, int], np.ndarray] = {}
    sim = problem.simulate(theta)
    for k, (j, s0) in enumerate(zip(problem.objs.tolist(), problem.starts.tolist(), strict=True)):
        out[(j, s0)] = states[k]
        for i in range(1, problem.window):
            if (s0 + i) % every == 0:
                # position from the simulation, velocity by a central difference of it
                vel = (sim[k, i + 1] - sim[k, i - 1]) / (2 * problem.ts)
                out[(j, s0 + i)] = np.concatenate([sim[k, i, :dim], vel])
    return out


def _fit(problem: _Problem, phys0: np.ndarray | None = None) -> tuple[Any, np.ndarray]:
    from scipy.optimize import least_squares

    theta0 = np.concatenate(
        [np.zeros(problem.n_phys) if phys0 is None else phys0, problem.x0]
    )
    lo = np.full(theta0.size, -np.inf)
    hi = np.full(theta0.size, np.inf)
    g = problem.n_groups
    lo[: 2 * g], hi[: 2 * g] = -0.5, 1.0
    lo[2 * g], hi[2 * g] = 0.0, 1.0
    lo[2 * g + 1], hi[2 * g + 1] = 0.0, 0.1
    scale = np.ones(theta0.size)
    scale[2 * g] = 0.01
    scale[2 * g + 1] = 0.001
    res = least_squares(
        problem.residuals,
        theta0,
        jac_sparsity=problem.sparsity(),
        bounds=(lo, hi),
        x_scale=scale,
        method="trf",
        xtol=1e-8,
        ftol=1e-8,
        max_nfev=MAX_NFEV,
    )
    jac = res.jac.toarray() if hasattr(res.jac, "toarray") else np.asarray(res.jac)
    n = int(problem.mask.sum()) * problem.dim
    dof = max(1, n - theta0.size)
    s2 = 2 * res.cost / dof
    cov = s2 * np.linalg.pinv(jac.T @ jac)
    return res, np.sqrt(np.clip(np.diag(cov)[: problem.n_phys], 0.0, None))


@dataclass
class _JoinedFit:
    """The result of :func:`_fit_joined`, with the fields of ``least_squares``' result that
    :func:`_result` reads."""

    x: np.ndarray
    fun: np.ndarray
    cost: float
    nfev: int
    status: int
    joined: bool = True


def _chains(problem: _Problem) -> list[list[int]]:
    """The windows of ``problem`` in chains: one object's windows that follow each other
    without a gap (the next starts where the last ends), in time order."""
    order = np.lexsort((problem.starts, problem.objs))
    chains: list[list[int]] = []
    for k in order.tolist():
        last = chains[-1][-1] if chains else None
        if (
            last is not None
            and problem.objs[last] == problem.objs[k]
            and problem.starts[last] + problem.window == problem.starts[k]
        ):
            chains[-1].append(k)
        else:
            chains.append([k])
    return chains


def _fit_joined(
    problem: _Problem, theta: np.ndarray
) -> tuple[_JoinedFit, np.ndarray] | None:
    """Refit with the windows of each chain joined: a window starts at the state the one
    before it ends in (multiple shooting with its continuity conditions), so each chain of
    windows is one simulated trajectory with one free initial state.

    Condensed Gauss-Newton from ``theta`` (a fit of the windows apart): each step linearizes
    the residuals and the windows' end states in the constants and the window states, writes
    every later window's state change through the continuity conditions as a function of the
    chain's first state and the constants, and solves the linear least squares in those
    alone (a chain's first state, the constants); the step is halved while it does not lower
    the residuals plus the continuity defects. Jacobians by central differences. Returns
    ``None`` when a step cannot be computed (a singular or non-finite system): the caller
    keeps the fit of the windows apart.
    """
    npx, dim = problem.n_phys, problem.dim
    nb, ns = len(problem.starts), 2 * dim
    g = problem.n_groups
    lo = np.full(npx, -np.inf)
    hi = np.full(npx, np.inf)
    lo[: 2 * g], hi[: 2 * g] = -0.5, 1.0
    lo[2 * g], hi[2 * g] = 0.0, 1.0
    lo[2 * g + 1], hi[2 * g + 1] = 0.0, 0.1
    chains = _chains(problem)
    nc = len(chains)
    mask = problem.mask[..., None]
    hp = np.full(npx, 1e-6)
    hx = np.concatenate([np.full(dim, 1e-7), np.full(dim, 1e-6)])  # m, m/s
    tscale = np.concatenate([np.ones(dim), np.full(dim, problem.ts)])  # velocity defects in m
    phys = np.clip(theta[:npx].copy(), lo, hi)
    states = theta[npx:].reshape(nb, ns).copy()

    def run(ph: np.ndarray, st: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pos, end = problem.integrate(np.concatenate([ph, st.ravel()]))
        return ((pos - problem.target) * mask).reshape(nb, -1), end

    def merit(r: np.ndarray, end: np.ndarray, st: np.ndarray) -> float:
        d = sum(
            float(np.sum(((end[a] - st[b]) * tscale) ** 2))
            for ch in chains for a, b in zip(ch[:-1], ch[1:], strict=True)
        )
        return float(np.sum(r * r)) + r.shape[1] * d

    r, end = run(phys, states)
    nfev, status = 1, 0
    jac = np.zeros((0, 0))
    for _ in range(MAX_JOINED_ITER):
        rt = np.empty(r.shape + (npx,))
        et = np.empty((nb, ns, npx))
        for i in range(npx):
            e = np.zeros(npx)
            e[i] = hp[i]
            (rp, ep), (rm, em) = run(phys + e, states), run(phys - e, states)
            rt[..., i], et[..., i] = (rp - rm) / (2 * hp[i]), (ep - em) / (2 * hp[i])
        rx = np.empty(r.shape + (ns,))
        ex = np.empty((nb, ns, ns))
        for i in range(ns):
            e = np.zeros(ns)
            e[i] = hx[i]
            (rp, ep), (rm, em) = run(phys, states + e), run(phys, states - e)
            rx[..., i], ex[..., i] = (rp - rm) / (2 * hx[i]), (ep - em) / (2 * hx[i])
        nfev += 2 * (npx + ns)
        # every window's state change as a + F dx0 + G dphys of its chain's first state
        cond: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, int]] = {}
        rows, rhs = [], []
        for ci, ch in enumerate(chains):
            a, f, gm = np.zeros(ns), np.eye(ns), np.zeros((ns, npx))
            for n, k in enumerate(ch):
                cond[k] = (a, f, gm, ci)
                jk = np.zeros((r.shape[1], nc * ns + npx))
                jk[:, ci * ns : (ci + 1) * ns] = rx[k] @ f
                jk[:, nc * ns :] = rt[k] + rx[k] @ gm
                rows.append(jk)
                rhs.append(-(r[k] + rx[k] @ a))
                if n + 1 < len(ch):
                    d = end[k] - states[ch[n + 1]]
                    a, f, gm = d + ex[k] @ a, ex[k] @ f, et[k] + ex[k] @ gm
        jac = np.concatenate(rows)
        try:
            sol = np.linalg.lstsq(jac, np.concatenate(rhs), rcond=None)[0]
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(sol)):
            return None
        dphys = sol[nc * ns :]
        dstates = np.stack([
            cond[k][0] + cond[k][1] @ sol[cond[k][3] * ns : (cond[k][3] + 1) * ns]
            + cond[k][2] @ dphys
            for k in range(nb)
        ])
        m0 = merit(r, end, states)
        step = 1.0
        for _ in range(12):
            ph1 = np.clip(phys + step * dphys, lo, hi)
            st1 = states + step * dstates
            r1, end1 = run(ph1, st1)
            nfev += 1
            if np.all(np.isfinite(r1)) and merit(r1, end1, st1) < m0:
                break
            step *= 0.5
        else:
            status = 2  # no step lowered the merit: at the solution to rounding
            break
        moved = float(np.max(np.abs(ph1 - phys)))
        phys, states, r, end = ph1, st1, r1, end1
        if moved < 1e-9:
            status = 1
            break
    n = int(problem.mask.sum()) * dim
    dof = max(1, n - jac.shape[1])
    s2 = float(np.sum(r * r)) / dof
    cov = s2 * np.linalg.pinv(jac.T @ jac)
    std = np.sqrt(np.clip(np.diag(cov)[nc * ns :], 0.0, None))
    x = np.concatenate([phys, states.ravel()])
    return _JoinedFit(x, r.ravel(), 0.5 * float(np.sum(r * r)), nfev, status), std


def _fit_windows(
    run: RecordedRun, scenario: Scenario, per_object: bool, windows: tuple[int, ...],
    trace: Any = None,
) -> tuple[_Problem, Any, np.ndarray]:
    """Fit over shooting windows of ``windows[0]`` samples, then again over each longer
    length of ``windows`` in turn, every fit started from the one before (its constants, and
    its states at the new windows' starts), and last with the longest windows joined
    (:func:`_fit_joined`)."""
    problem = _Problem(run, scenario, per_object, windows[0])
    res, std = _fit(problem)
    if trace is not None:
        trace(problem, res, std)
    for w in windows[1:]:
        init = _window_states(problem, res.x, w)
        problem = _Problem(run, scenario, per_object, w, init=init)
        res, std = _fit(problem, res.x[: problem.n_phys])
        if trace is not None:
            trace(problem, res, std)
    joined = _fit_joined(problem, res.x)
    if joined is not None:
        res, std = joined
        if trace is not None:
            trace(problem, res, std)
    return problem, res, std


def window_lengths(window: int, longest: int) -> tuple[int, ...]:
    """``window``, doubled while it stays within ``longest`` (and ``longest`` itself last)."""
    if window < 2 or longest < window:
        raise InputError("--window", None, f"needs 2 <= window <= longest, got {window}, "
                         f"{longest}")
    out = [window]
    while 2 * out[-1] <= longest:
        out.append(2 * out[-1])
    if out[-1] != longest:
        out.append(longest)
    return tuple(out)


def calibrate(
    run: RecordedRun,
    scenario: Scenario,
    per_object: str = "auto",
    window: int = 20,
    longest: int = 80,
    progress: Any = None,
) -> Calibration:
    """Fit ``c``, ``b`` and a viscous damping to ``run`` (see the module docstring).

    Parameters
    ----------
    run
        The recorded commands and positions.
    scenario
        The nominal scenario (its actuators, masses and the starting constants).
    per_object
        ``"yes"``, ``"no"`` or ``"auto"`` (per object where the data identify them).
    window, longest
        Samples per shooting window of the first fit and of the last: the fit is repeated
        over windows twice as long in turn (:func:`window_lengths`), each started from the
        one before.
    progress
        Called as ``progress(window, calibration_so_far)`` after each window length, and
        once more after the fit with the longest windows joined (``calibration.joined``).
    """
    if per_object not in ("auto", "yes", "no"):
        raise InputError("--per-object", None, f"must be auto, yes or no, not {per_object!r}")
    windows = window_lengths(window, longest)
    # no longer than the run allows (a short run keeps the lengths that fit it)
    span = len(run.measured) - 1 - run.delay
    windows = tuple(w for w in windows if w <= span) or windows[:1]

    def trace(problem: _Problem, res: Any, std: np.ndarray) -> None:
        if progress is not None:
            progress(problem.window, _result(problem, scenario, res, std))

    problem, res, std = _fit_windows(run, scenario, per_object != "no", windows, trace)
    g = problem.n_groups
    if per_object == "auto":
        rel = np.concatenate([std[:g] / (1 + res.x[:g]), std[g : 2 * g] / (1 + res.x[g : 2 * g])])
        if not np.all(rel < IDENTIFIABLE):
            problem, res, std = _fit_windows(run, scenario, False, windows, trace)
    return replace(_result(problem, scenario, res, std), windows=windows)


def _result(problem: _Problem, scenario: Scenario, res: Any, std: np.ndarray) -> Calibration:
    """The :class:`Calibration` of one fit."""
    g = problem.n_groups
    m = scenario.n_objects
    grp = np.arange(m) if problem.per_object else np.zeros(m, dtype=int)
    gamma, beta = res.x[:g], res.x[g : 2 * g]
    c = problem.c0 * (1 + gamma[grp])
    b = problem.b0 * (1 + beta[grp])
    r = np.abs(res.fun.reshape(-1, problem.dim)[problem.mask.ravel()])
    pos_err = np.linalg.norm(r, axis=1)
    return Calibration(
        c=c,
        b=b,
        c_std=problem.c0 * std[:g][grp],
        b_std=problem.b0 * std[g : 2 * g][grp],
        damping=float(res.x[2 * g]),
        damping_std=float(std[2 * g]),
        rolling=float(res.x[2 * g + 1]),
        rolling_std=float(std[2 * g + 1]),
        per_object=problem.per_object,
        rms=float(math.sqrt(np.mean(pos_err**2))) if pos_err.size else math.nan,
        residuals_p99=float(np.percentile(pos_err, 99)) if pos_err.size else math.nan,
        nominal_c=problem.c0,
        nominal_b=problem.b0,
        samples=int(pos_err.size),
        cost=float(res.cost),
        nfev=int(res.nfev),
        status=int(res.status),
        joined=bool(getattr(res, "joined", False)),
    )
