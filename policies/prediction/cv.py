"""Constant velocity: a linear ``KalmanFilter`` on ``[x, y, vx, vy]`` (filterpy)."""

from __future__ import annotations

import math

import numpy as np
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import KalmanFilter

from policies.prediction.base import (
    Prediction,
    check_horizon,
    check_nonnegative,
    check_positive,
    meas_var,
    reading,
    require_initialized,
)


class ConstantVelocityPredictor:
    """Kalman filter on ``[x, y, vx, vy]`` with continuous white-noise acceleration.

    Readings are the sensor's position (std ``meas_std_m``) and, when given,
    its velocity (std ``vel_std_m_s``), both fused at every update. The first
    reading starts the track with exactly the sensor's variances; without a
    velocity reading the velocity starts at zero with std
    ``init_speed_std_m_s``, so the second position sets it by finite
    difference. ``accel_std_m_s2`` is the white acceleration's spectral
    density, sqrt(m^2/s^3): it covers the manoeuvres the model does not carry.
    """

    def __init__(
        self,
        meas_std_m: float = 0.5,
        vel_std_m_s: float = 0.5,
        accel_std_m_s2: float = 3.0,
        init_speed_std_m_s: float = 15.0,
    ):
        self._r = meas_var(meas_std_m)
        self._rv = meas_var(vel_std_m_s, "vel_std_m_s")
        self._accel_var = check_nonnegative("accel_std_m_s2", accel_std_m_s2) ** 2
        self._init_vel_var = check_positive("init_speed_std_m_s", init_speed_std_m_s) ** 2
        self._r4 = np.diag([self._r, self._r, self._rv, self._rv])
        self._r2 = self._r * np.eye(2)
        self._transitions: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self.reset()

    def reset(self) -> None:
        kf = KalmanFilter(dim_x=4, dim_z=4)
        kf.x = np.zeros(4)
        self._kf = kf
        self._n_updates = 0

    def _transition(self, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """``(F, Q)`` over ``dt_s``, made once per step length (read-only): building Q was a quarter of an update."""
        fq = self._transitions.get(dt_s)
        if fq is None:
            f = np.eye(4)
            f[0, 2] = f[1, 3] = dt_s
            # order_by_dim=False matches the [x, y, vx, vy] layout.
            q = Q_continuous_white_noise(
                dim=2, dt=dt_s, spectral_density=self._accel_var, block_size=2, order_by_dim=False
            )
            f.setflags(write=False)
            q.setflags(write=False)
            fq = self._transitions[dt_s] = (f, q)
        return fq

    def update(self, position_xy: np.ndarray, elapsed_s: float, velocity_xy: np.ndarray | None = None) -> None:
        """Predict ``elapsed_s`` forward, then fuse the reading (the first call initialises)."""
        z, vel = reading(position_xy, velocity_xy)
        dt_s = check_positive("elapsed_s", elapsed_s)
        if self._n_updates == 0:
            v0, var = (np.zeros(2), self._init_vel_var) if vel is None else (vel, self._rv)
            self._kf.x = np.array([z[0], z[1], v0[0], v0[1]])
            self._kf.P = np.diag([self._r, self._r, var, var])
        else:
            f, q = self._transition(dt_s)
            self._kf.predict(F=f, Q=q)
            if vel is None:
                self._kf.update(z, R=self._r2, H=np.eye(2, 4))
            else:
                self._kf.update(np.concatenate([z, vel]), R=self._r4, H=np.eye(4))
        self._n_updates += 1

    def predict(self, horizon_steps: int, step_s: float) -> Prediction:
        """Roll the mean and covariance forward without touching the filter."""
        h, step_s = check_horizon(horizon_steps, step_s)
        require_initialized(self)
        f, q = self._transition(step_s)
        x, p = self._kf.x.copy(), self._kf.P.copy()
        means, covs = np.empty((h, 2)), np.empty((h, 2, 2))
        for k in range(h):
            x, p = f @ x, f @ p @ f.T + q
            means[k], covs[k] = x[:2], p[:2, :2]
        return Prediction(means, covs, self._kf.x[2:4], self._kf.x[:2], self._kf.P[:2, :2], self._kf.P[2:, 2:])

    def horizon_sigma(self, horizon_steps: int, step_s: float) -> tuple[float, int]:
        """:attr:`Prediction.sigma` of :meth:`predict` without rolling the means: ``(sigma, bytes processed)``.

        The radius needs only this. Continuous white-noise acceleration
        composes exactly, so knot ``k``'s covariance is one transition of
        ``k * step_s``, and its position trace is ``a + 2bt + ct^2 + (2q/3)t^3``
        in ``t = k * step_s``: ``a``, ``b`` and ``c`` are the traces of the
        filter covariance's position, position-velocity and velocity blocks,
        ``q`` the acceleration's spectral density. With ``c, q >= 0`` it is
        convex in time, so the worst knot is the first or the last: six
        entries of ``P`` read, and no covariance made.
        """
        h, step_s = check_horizon(horizon_steps, step_s)
        require_initialized(self)
        p = self._kf.P
        a, b, c = p[0, 0] + p[1, 1], p[0, 2] + p[1, 3], p[2, 2] + p[3, 3]
        worst = max(a + 2 * b * t + c * t * t + 2 * self._accel_var * t**3 / 3 for t in (step_s, h * step_s))
        return math.sqrt(max(float(worst), 0.0)), 6 * p.itemsize

    @property
    def n_updates(self) -> int:
        """Readings fused since the last reset."""
        return self._n_updates

    @property
    def initialized(self) -> bool:
        return self._n_updates > 0

    def filtered(self) -> tuple[np.ndarray, np.ndarray]:
        require_initialized(self)
        return self._kf.x[:2].copy(), self._kf.x[2:4].copy()

    @property
    def state_nbytes(self) -> int:
        return int(self._kf.x.nbytes + self._kf.P.nbytes) if self.initialized else 0

    @property
    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """The filter's state ``[x, y, vx, vy]`` and covariance (not copies)."""
        return self._kf.x, self._kf.P
