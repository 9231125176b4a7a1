"""State estimation from measured positions: the filtered derivative of paper eqs. (27)-(28)."""

from __future__ import annotations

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

    def estimate(self, positions: np.ndarray) -> np.ndarray:
        """Eq. (28): feed the positions and return the interleaved state estimate ``(M, 2D)``."""
        v = self.update(positions)
        return interleave(np.asarray(positions, dtype=float), v)
