"""Unicycle (CTRV) prediction: an ``UnscentedKalmanFilter`` on ``[x, y, v, theta, omega]``; follows turns."""

from __future__ import annotations

import numpy as np

from policies.prediction.base import Prediction, check_nonnegative
from policies.prediction.polar import PolarUKF, WarmStartedPredictor, ctrv_move, to_world_velocity, world_velocity_cov


class UnicyclePredictor(WarmStartedPredictor):
    """UKF on the CTRV model ``[x, y, v, theta, omega]``: follows turning agents.

    ``accel_std_m_s2`` and ``yaw_accel_std_rad_s2`` are the white-noise
    longitudinal and yaw accelerations that let speed and turn rate drift.
    """

    def __init__(
        self,
        meas_std_m: float = 0.5,
        vel_std_m_s: float = 0.5,
        accel_std_m_s2: float = 1.0,
        yaw_accel_std_rad_s2: float = 0.2,
        warmup_updates: int = 5,
        init_omega_std_rad_s: float = 0.5,
    ):
        super().__init__(meas_std_m, vel_std_m_s, warmup_updates, init_omega_std_rad_s, accel_std_m_s2)
        self._accel_std = check_nonnegative("accel_std_m_s2", accel_std_m_s2)
        self._yaw_std = check_nonnegative("yaw_accel_std_rad_s2", yaw_accel_std_rad_s2)
        self._f: PolarUKF | None = None

    def _start(self, x5: np.ndarray, p5: np.ndarray) -> None:
        self._f = PolarUKF(ctrv_move, self._accel_std, self._yaw_std, self._meas_var, self._vel_var, x5, p5)

    def _step(self, z: np.ndarray, dt_s: float) -> None:
        self._f.step(z, dt_s)

    def _rollout(self, h: int, step_s: float) -> Prediction:
        means, covs = self._f.rollout(h, step_s)
        x, p = self._f.ukf.x, self._f.ukf.P
        return Prediction(
            means[:, :2], covs[:, :2, :2], to_world_velocity(x), x[:2], p[:2, :2], world_velocity_cov(x, p)
        )

    def _state(self) -> np.ndarray:
        return self._f.ukf.x

    def _polar_nbytes(self) -> int:
        return self._f.nbytes
