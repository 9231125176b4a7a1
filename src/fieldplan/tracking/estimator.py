"""State estimation from measured positions: the filtered derivative of paper eqs. (27)-(28),
and an observer of the force the planner's model does not know."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..notation import interleave


class VelocityFilter:
    """Velocity of every ball from its measured positions, paper eq. (27):

    ``H(z) = (z - 1) / (T z + Ts - T)``,

    i.e. the difference equation ``T w[n] = (T - Ts) w[n-1] + p[n] - p[n-1]``. It is the
    backward difference ``(z - 1) / (Ts z)`` followed by a first-order low pass with unit DC
    gain and its pole at ``z = 1 - Ts / T`` (stable for ``T > Ts / 2``; ``T = Ts`` is the
    plain backward difference).

    Choice of ``T`` (default 0.05 s = 5 Ts, pole 0.8): with the command line's camera noise
    (0.2 mm) the plain backward difference (``T = Ts``) has a velocity noise of
    ``sqrt(2) 0.2 mm / 10 ms = 28 mm/s``, which the LQR's velocity gain (0.49 N s/m for a
    10 mm ball) turns into 14 mN of force noise, a third of a coil's peak force. The noise's
    standard deviation is ``sigma sqrt(2 / (T (2 T - Ts)))`` (the sum of the squared impulse
    response): 7.3 mm/s at ``T = 3 Ts``, 4.2 mm/s at ``T = 5 Ts``. The price is a lag of about
    ``T - Ts / 2``, which the tracker keeps out of the tracking error by filtering the
    reference through the same ``H(z)`` (``ControllerSettings.filter_reference``). Measured on
    synthetic plans (``fieldplan.tracking.problems``) with noise and one sample of delay:
    saturated steps fall from 51 to 7 between ``T = 3 Ts`` and ``5 Ts`` on a four-ball 2 s
    plan while the NRMSE stays within 0.02 % from ``T = 3 Ts`` to ``8 Ts``.

    Parameters
    ----------
    filter_time
        ``T``, s.
    sample_time
        ``Ts``, s.
    positions
        ``(M, D)`` initial positions (the filter starts at rest there).
    velocities
        ``(M, D)`` initial velocity estimate (default zero).
    """

    def __init__(
        self,
        filter_time: float,
        sample_time: float,
        positions: np.ndarray,
        velocities: np.ndarray | None = None,
    ) -> None:
        if not filter_time > sample_time / 2:
            raise ValueError(
                f"filter time T = {filter_time:g} s must exceed Ts / 2 = {sample_time / 2:g} s "
                "(the pole 1 - Ts/T must lie inside the unit circle)"
            )
        self.filter_time = float(filter_time)
        self.sample_time = float(sample_time)
        self._last = np.array(positions, dtype=float)
        self._velocity = (
            np.zeros_like(self._last) if velocities is None else np.array(velocities, float)
        )

    @property
    def pole(self) -> float:
        """The pole ``1 - Ts / T`` of ``H(z)``."""
        return 1.0 - self.sample_time / self.filter_time

    def transfer_function(self) -> tuple[list[float], list[float]]:
        """``(num, den)`` of ``H(z)`` in descending powers of ``z`` (for ``scipy.signal.dlti``)."""
        return [1.0, -1.0], [self.filter_time, self.sample_time - self.filter_time]

    def update(self, positions: np.ndarray) -> np.ndarray:
        """Feed the positions ``(M, D)`` of a new sample; return the velocity estimate."""
        p = np.asarray(positions, dtype=float)
        t, ts = self.filter_time, self.sample_time
        self._velocity = ((t - ts) * self._velocity + (p - self._last)) / t
        self._last = p.copy()
        return self._velocity.copy()

    def shift(self, positions: np.ndarray, velocities: np.ndarray) -> None:
        """Move the filter's memory (last position, velocity estimate) by ``(M, D)`` each: as
        if the signal fed so far had been that much different lately. A replanned reference
        takes over this way without a jump in its filtered velocity."""
        self._last = self._last + np.asarray(positions, dtype=float)
        self._velocity = self._velocity + np.asarray(velocities, dtype=float)

    def estimate(self, positions: np.ndarray) -> np.ndarray:
        """Eq. (28): feed the positions and return the interleaved state estimate ``(M, 2D)``."""
        v = self.update(positions)
        return interleave(np.asarray(positions, dtype=float), v)


class DisturbanceObserver:
    """Unmodelled force on every object, from its measured positions and the commanded force.

    Each object and axis gets the body's discretized model (:func:`~fieldplan.tracking.lqr.
    body_model`) with a constant unknown force ``d`` added to the input::

        [x, v, d][n+1] = [[A, B], [0, 1]] [x, v, d][n] + [B; 0] f[n],    y[n] = x[n] + noise

    and a steady-state Kalman filter (SciPy's discrete Riccati solver) estimates ``d``: the
    force the planner's model does not know (viscous damping, rolling resistance, the error of
    the field constants), which the controller then subtracts from its force (the classic
    disturbance-observer extension of eq. 29). The filter's design noises are the camera's
    position noise ``noise`` (m, per axis) and ``rate``, the standard deviation of the
    disturbance's change per second (N/s, a random walk).

    Choice of ``rate`` (default 0.02 N/s): the disturbances to follow change on the time scale
    of a move, e.g. damping ``0.01 N s/m`` times a speed that goes from 0 to 0.3 m/s and back
    within a second (about 6 mN/s), or a 5-10 % force error on planned forces of ~6 mN that
    change sign within a second (about 12 mN/s). With ``noise = 0.2 mm`` and a 10 mm ball this
    puts the estimate's bandwidth near 3 Hz, well below the 50 Hz Nyquist rate of the loop.

    The positions fed to :meth:`correct` are the camera's, which show the state ``delay``
    samples ago; the force fed with them must be the one applied at that time, which is the
    caller's business (the tracker keeps the history).

    Parameters
    ----------
    bodies
        The objects' bodies (``kind`` point, drag or overdamped).
    sample_time
        ``Ts``, s.
    positions
        ``(M, D)`` initial positions (at rest, no disturbance).
    noise
        Design standard deviation of the measured positions, m (> 0).
    rate
        Design standard deviation of the disturbance's change, N/s (> 0).
    """

    def __init__(
        self,
        bodies: Sequence[object],
        sample_time: float,
        positions: np.ndarray,
        noise: float = 2e-4,
        rate: float = 0.02,
    ) -> None:
        import scipy.linalg

        from .lqr import body_model

        if not noise > 0 or not rate > 0:
            raise ValueError(f"noise and rate must be positive, got {noise!r} and {rate!r}")
        ts = float(sample_time)
        self._a: list[np.ndarray] = []
        self._b: list[np.ndarray] = []
        self._gain: list[np.ndarray] = []
        for body in bodies:
            a2, b2 = body_model(body, ts)
            a1, b1 = a2[:2, :2], b2[:2, :1]  # one axis (the axes are decoupled and alike)
            a = np.block([[a1, b1], [np.zeros((1, 2)), np.ones((1, 1))]])
            b = np.vstack([b1, [[0.0]]])
            c = np.array([[1.0, 0.0, 0.0]])
            w = np.diag([0.0, 0.0, (rate * ts) ** 2])
            p = scipy.linalg.solve_discrete_are(a.T, c.T, w, np.array([[noise**2]]))
            gain = p @ c.T / (c @ p @ c.T + noise**2)  # (3, 1), the "current" estimator
            self._a.append(a)
            self._b.append(b[:, 0])
            self._gain.append(gain[:, 0])
        pos = np.asarray(positions, dtype=float)
        m, d = pos.shape
        #: ``(M, D, 3)`` estimate of ``[x, v, d]`` at the time of the last (or next) measurement
        self._pred = np.zeros((m, d, 3))
        self._pred[..., 0] = pos
        self.disturbance = np.zeros((m, d))

    def correct(self, positions: np.ndarray) -> np.ndarray:
        """Feed the measured ``positions (M, D)``; returns the disturbance estimate ``(M, D)``,
        N. Call :meth:`predict` before the next measurement."""
        y = np.asarray(positions, dtype=float)
        for j, gain in enumerate(self._gain):
            self._pred[j] += (y[j] - self._pred[j, :, 0])[:, None] * gain[None, :]
            self.disturbance[j] = self._pred[j, :, 2]
        return self.disturbance.copy()

    def reset(self, positions: np.ndarray) -> None:
        """Start again at rest at ``positions (M, D)`` with no disturbance (the gains are
        kept: no Riccati equation is solved again)."""
        self._pred[:] = 0.0
        self._pred[..., 0] = np.asarray(positions, dtype=float)
        self.disturbance[:] = 0.0

    def predicted_positions(self) -> np.ndarray:
        """``(M, D)`` the model's prediction of the next measurement (after :meth:`predict`),
        m: what a lost camera frame is replaced by."""
        return self._pred[..., 0].copy()

    def predict(self, forces: np.ndarray) -> None:
        """Move the estimate one step on under the model ``forces (M, D)`` (N) applied from
        the time of the last measurement on."""
        f = np.asarray(forces, dtype=float)
        for j, (a, b) in enumerate(zip(self._a, self._b, strict=True)):
            self._pred[j] = self._pred[j] @ a.T + f[j][:, None] * b[None, :]
