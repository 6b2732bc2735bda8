"""IMM prediction: an ``IMMEstimator`` mixing a constant-velocity mode and a CTRV mode.

``IMMEstimator`` needs one state dimension for all its filters, so the
constant-velocity mode is written in the 5-state CTRV space (speed and
heading held, ``omega`` forced to 0) and both modes are UKFs.
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import IMMEstimator

from policies.prediction.base import Prediction, check_nonnegative
from policies.prediction.polar import (
    PolarUKF,
    WarmStartedPredictor,
    ctrv_move,
    cv_move,
    to_world_velocity,
    world_velocity_cov,
)


def _switch_matrix(rate_hz: float, dt_s: float) -> np.ndarray:
    """Exact transition matrix over ``dt_s`` of a symmetric two-mode Markov chain switching at ``rate_hz``.

    Deriving it from a rate (not a per-step probability) keeps the IMM right
    when the caller skips steps.
    """
    p = 0.5 * (1.0 - math.exp(-2.0 * rate_hz * dt_s))
    return np.array([[1.0 - p, p], [p, 1.0 - p]])


class IMMPredictor(WarmStartedPredictor):
    """IMM of a near-constant-velocity mode and a CTRV mode, both UKFs in the CTRV space.

    The CV mode holds speed and heading (``omega`` forced to 0) with little
    noise; the CTRV mode lets the turn rate drift. Over the horizon each mode
    is rolled out on its own and the two are moment-matched at every knot with
    the mode probabilities propagated by the switching chain, so the
    covariance also carries the disagreement between "goes straight" and
    "keeps turning".
    """

    def __init__(
        self,
        meas_std_m: float = 0.5,
        vel_std_m_s: float = 0.5,
        cv_accel_std_m_s2: float = 0.5,
        cv_yaw_accel_std_rad_s2: float = 0.02,
        ctrv_accel_std_m_s2: float = 1.0,
        ctrv_yaw_accel_std_rad_s2: float = 0.3,
        switch_rate_hz: float = 0.1,
        warmup_updates: int = 5,
        init_omega_std_rad_s: float = 0.5,
    ):
        super().__init__(meas_std_m, vel_std_m_s, warmup_updates, init_omega_std_rad_s, ctrv_accel_std_m_s2)
        self._noise = {
            "cv": (
                check_nonnegative("cv_accel_std_m_s2", cv_accel_std_m_s2),
                check_nonnegative("cv_yaw_accel_std_rad_s2", cv_yaw_accel_std_rad_s2),
            ),
            "ctrv": (
                check_nonnegative("ctrv_accel_std_m_s2", ctrv_accel_std_m_s2),
                check_nonnegative("ctrv_yaw_accel_std_rad_s2", ctrv_yaw_accel_std_rad_s2),
            ),
        }
        self._rate = check_nonnegative("switch_rate_hz", switch_rate_hz)
        self._modes: list[PolarUKF] = []
        self._imm: IMMEstimator | None = None

    def _start(self, x5: np.ndarray, p5: np.ndarray) -> None:
        self._modes = [
            PolarUKF(cv_move, *self._noise["cv"], self._meas_var, self._vel_var, x5, p5),
            PolarUKF(ctrv_move, *self._noise["ctrv"], self._meas_var, self._vel_var, x5, p5),
        ]
        # M is replaced by the elapsed time's transition matrix at every step.
        self._imm = IMMEstimator([m.ukf for m in self._modes], np.array([0.5, 0.5]), np.eye(2))

    def _step(self, z: np.ndarray, dt_s: float) -> None:
        imm = self._imm
        imm.M = _switch_matrix(self._rate, dt_s)
        # IMMEstimator computes its mixing weights at the end of update() with
        # the M it had then; recompute them for this step's M.
        imm._compute_mixing_probabilities()
        for m in self._modes:
            m.set_noise(dt_s)
            m.set_reading(len(z) == 4)
        # IMMEstimator.predict(u) calls f.predict(u): for a UKF that is the dt.
        imm.predict(dt_s)
        imm.update(z)
        for m in self._modes:
            m.ukf.P = 0.5 * (m.ukf.P + m.ukf.P.T)

    def _rollout(self, h: int, step_s: float) -> Prediction:
        rolls = [m.rollout(h, step_s) for m in self._modes]
        means_m = np.stack([r[0][:, :2] for r in rolls])  # (mode, h, 2)
        covs_m = np.stack([r[1][:, :2, :2] for r in rolls])  # (mode, h, 2, 2)
        # Mode probabilities at each knot: mu_k = mu_0 M^k.
        step_m = _switch_matrix(self._rate, step_s)
        mus = np.empty((h, len(rolls)))
        mu = self._imm.mu
        for k in range(h):
            mu = mu @ step_m
            mus[k] = mu
        means = np.einsum("hm,mhi->hi", mus, means_m)
        d = means_m - means
        covs = np.einsum("hm,mhij->hij", mus, covs_m + d[..., :, None] * d[..., None, :])
        vel = self._imm.mu @ np.stack([to_world_velocity(m.ukf.x) for m in self._modes])
        x, p = self._imm.x, self._imm.P
        return Prediction(means, covs, vel, x[:2], p[:2, :2], world_velocity_cov(x, p))

    @property
    def mode_probabilities(self) -> np.ndarray:
        """``[P(cv), P(ctrv)]``; uniform before the polar filters start."""
        return self._imm.mu.copy() if self._started else np.array([0.5, 0.5])

    def _state(self) -> np.ndarray:
        return self._imm.x

    def _polar_nbytes(self) -> int:
        return sum(m.nbytes for m in self._modes) + int(self._imm.mu.nbytes)
