"""The field's constants and a viscous damping from a recorded run (nonlinear least squares).

Model of object ``j`` (paper eqs. 15, 19-20, plus damping)::

    m_e,j p'' = sum_a v_a G_a(p; c_j, b_j) - d p'

fitted to the recorded commands ``v`` and camera positions by **multiple shooting**: the run
is cut into windows of ``window`` samples; each window of each object starts from its own
free initial position and velocity, is integrated with RK4 under the recorded commands
(held over a sample), and its positions are compared with the camera's, ``delay`` samples
later. The unknowns are ``c_j = c0 (1 + gamma_j)``, ``b_j = b0 (1 + beta_j)`` (one pair per
object, or one for all), ``d >= 0`` and the window states; ``scipy.optimize.least_squares``
(trust region, finite-difference Jacobian with its sparsity given) solves it. Samples with no
valid position (lost, occluded, after a stop) are left out.

The uncertainty is the usual linearization: ``cov = s^2 (J^T J)^-1`` with
``s^2 = |r|^2 / (n - p)``, from the Jacobian at the solution. With ``per_object = "auto"``
one pair per object is kept only when every object's relative standard deviation of ``c``
and ``b`` is under :data:`IDENTIFIABLE` (else one pair for all).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InputError
from ..model import ActuatorArray, MonopoleField, build_model
from ..scenario import Scenario

#: Relative standard deviation under which a per-object constant counts as identified.
IDENTIFIABLE = 0.01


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
    per_object
        Whether one pair per object was fitted.
    rms
        RMS position residual, m; ``residuals_p99`` its 99th percentile of absolute values.
    nominal_c, nominal_b
        ``(M,)`` the scenario's constants.
    samples
        Position samples used.
    cost, nfev, status
        ``least_squares``' final cost, evaluations and status.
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
            f"damping {self.damping:.5f} +- {self.damping_std:.5f} N s/m; "
            f"{'one c, b per object' if self.per_object else 'one c, b for all objects'}; "
            f"residual RMS {1e3 * self.rms:.3f} mm, p99 {1e3 * self.residuals_p99:.3f} mm over "
            f"{self.samples} positions; {self.nfev} evaluations"
        )
        return "\n".join(lines)

    def header(self, source: str) -> str:
        """Comment lines for the calibrated scenario file."""
        return (
            f"calibrated by fieldplan calibrate from {source}\n"
            f"viscous damping {self.damping:.6f} +- {self.damping_std:.6f} N s/m (not part of "
            "the scenario: the tracker's observer handles it)\n"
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
    c0: np.ndarray  # (M,) nominal c
    b0: np.ndarray  # (M,) nominal b
    me: np.ndarray  # (M,) effective masses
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
        self, run: RecordedRun, scenario: Scenario, per_object: bool, window: int
    ) -> None:
        model = build_model(scenario)
        field = model.field
        if not isinstance(field, MonopoleField):
            raise InputError(scenario.source, "field.model", "calibration fits the monopole only")
        self.actuators = field.actuators
        self.c0 = np.broadcast_to(np.asarray(field.c, float), (scenario.n_objects,)).copy()
        self.b0 = np.broadcast_to(np.asarray(field.b, float), (scenario.n_objects,)).copy()
        self.me = model.effective_masses()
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
        self.n_phys = 2 * self.n_groups + 1
        dim = meas.shape[2]
        self.dim = dim
        # initial window states: the first position, velocity from a difference
        p0 = self.target[:, 0]
        p1 = np.where(self.mask[:, 2:3], self.target[:, 2], p0)
        x0 = np.concatenate([p0, (p1 - p0) / (2 * self.ts)], axis=1)
        self.x0 = x0.ravel()

    def unpack(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
        g = self.n_groups
        gamma, beta, damp = theta[:g], theta[g : 2 * g], float(theta[2 * g])
        states = theta[self.n_phys :].reshape(len(self.starts), 2 * self.dim)
        grp = self.objs if self.per_object else np.zeros_like(self.objs)
        c = self.c0[self.objs] * (1.0 + gamma[grp])
        b = self.b0[self.objs] * (1.0 + beta[grp])
        return c, b, damp, states

    def simulate(self, theta: np.ndarray) -> np.ndarray:
        """``(B, W+1, D)`` positions of every window."""
        c, b, damp, states = self.unpack(theta)
        field = MonopoleField(actuators=self.actuators, c=c, b=b)
        me = self.me[self.objs][:, None]
        dim, ts = self.dim, self.ts
        p, vel = states[:, :dim].copy(), states[:, dim:].copy()
        out = np.empty((len(p), self.window + 1, dim))
        out[:, 0] = p

        def acc(q: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
            f = np.einsum("bad,ba->bd", field.all_gains(q), v)
            return (f - damp * u) / me

        for i in range(self.window):
            v = self.v[:, i]
            k1p, k1v = vel, acc(p, vel, v)
            k2p, k2v = vel + 0.5 * ts * k1v, acc(p + 0.5 * ts * k1p, vel + 0.5 * ts * k1v, v)
            k3p, k3v = vel + 0.5 * ts * k2v, acc(p + 0.5 * ts * k2p, vel + 0.5 * ts * k2v, v)
            k4p, k4v = vel + ts * k3v, acc(p + ts * k3p, vel + ts * k3v, v)
            p = p + ts / 6 * (k1p + 2 * k2p + 2 * k3p + k4p)
            vel = vel + ts / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
            out[:, i + 1] = p
        return out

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
            s[r0:r1, 2 * g] = 1
            s[r0:r1, self.n_phys + k * 2 * dim : self.n_phys + (k + 1) * 2 * dim] = 1
        return s


def _fit(problem: _Problem) -> tuple[Any, np.ndarray]:
    from scipy.optimize import least_squares

    theta0 = np.concatenate([np.zeros(problem.n_phys), problem.x0])
    lo = np.full(theta0.size, -np.inf)
    hi = np.full(theta0.size, np.inf)
    g = problem.n_groups
    lo[: 2 * g], hi[: 2 * g] = -0.5, 1.0
    lo[2 * g], hi[2 * g] = 0.0, 1.0
    scale = np.ones(theta0.size)
    scale[2 * g] = 0.01
    res = least_squares(
        problem.residuals,
        theta0,
        jac_sparsity=problem.sparsity(),
        bounds=(lo, hi),
        x_scale=scale,
        method="trf",
        xtol=1e-10,
        ftol=1e-12,
        max_nfev=200,
    )
    jac = res.jac.toarray() if hasattr(res.jac, "toarray") else np.asarray(res.jac)
    n = int(problem.mask.sum()) * problem.dim
    dof = max(1, n - theta0.size)
    s2 = 2 * res.cost / dof
    cov = s2 * np.linalg.pinv(jac.T @ jac)
    return res, np.sqrt(np.clip(np.diag(cov)[: problem.n_phys], 0.0, None))


def calibrate(
    run: RecordedRun, scenario: Scenario, per_object: str = "auto", window: int = 20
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
    window
        Samples per shooting window.
    """
    if per_object not in ("auto", "yes", "no"):
        raise InputError("--per-object", None, f"must be auto, yes or no, not {per_object!r}")
    problem = _Problem(run, scenario, per_object != "no", window)
    res, std = _fit(problem)
    g = problem.n_groups
    if per_object == "auto":
        rel = np.concatenate([std[:g] / (1 + res.x[:g]), std[g : 2 * g] / (1 + res.x[g : 2 * g])])
        if not np.all(rel < IDENTIFIABLE):
            problem = _Problem(run, scenario, False, window)
            res, std = _fit(problem)
            g = 1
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
        per_object=problem.per_object,
        rms=float(math.sqrt(np.mean(pos_err**2))) if pos_err.size else math.nan,
        residuals_p99=float(np.percentile(pos_err, 99)) if pos_err.size else math.nan,
        nominal_c=problem.c0,
        nominal_b=problem.b0,
        samples=int(pos_err.size),
        cost=float(res.cost),
        nfev=int(res.nfev),
        status=int(res.status),
    )
