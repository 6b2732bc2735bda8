"""The polar (CTRV) machinery shared by the UKF and IMM predictors.

The CTRV state is ``[x, y, v, theta, omega]`` (unicycle with constant speed
and turn rate). Heading is kept *unwrapped* inside the filters: the
sigma-point mean of theta is a circular mean taken around the central sigma
point, and residuals are wrapped. Theta therefore never jumps by 2 pi, which
is what makes the IMM's plain linear mixing of states safe.

The polar filters cannot start from one position: heading is unknown until the
agent has been seen moving. They therefore warm up on the constant-velocity
Kalman filter (whose large initial velocity covariance makes its second update
a finite-difference velocity estimate) and switch to the polar state after
``warmup_updates`` measurements; until then they predict with that filter.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from darrms_env.checks import integer
from policies.prediction.base import (
    Prediction,
    check_horizon,
    check_nonnegative,
    check_positive,
    meas_var,
    reading,
)
from policies.prediction.cv import ConstantVelocityPredictor

# Below this speed the heading of a finite-difference velocity is meaningless;
# the floor bounds the heading variance handed to the polar filters.
_HEADING_SPEED_FLOOR_M_S = 1.0
N_POLAR = 5
# Keeps every heading sigma point within pi of the mean: the Merwe points used
# here (alpha=1, kappa=0) sit sqrt(N_POLAR) standard deviations out.
_THETA_VAR_CAP = (0.9 * math.pi / math.sqrt(N_POLAR)) ** 2
PX, PY, PV, PTHETA, POMEGA = range(N_POLAR)


def ctrv_move(s: np.ndarray, dt_s: float) -> np.ndarray:
    """Exact constant-turn-rate-and-velocity motion of ``(..., 5)`` states.

    Written with ``sinc`` so that ``omega -> 0`` needs no branch: the chord of
    an arc is ``v*dt*sinc(omega*dt/2)`` along the mid-arc heading.
    """
    s = np.asarray(s, dtype=float)
    v, th, om = s[..., PV], s[..., PTHETA], s[..., POMEGA]
    half = 0.5 * om * dt_s
    chord = v * dt_s * np.sinc(half / np.pi)
    out = s.copy()
    out[..., PX] += chord * np.cos(th + half)
    out[..., PY] += chord * np.sin(th + half)
    out[..., PTHETA] += om * dt_s
    return out


def cv_move(s: np.ndarray, dt_s: float) -> np.ndarray:
    """Constant velocity in the CTRV space: straight along theta, turn rate forced to 0."""
    out = np.asarray(s, dtype=float).copy()
    out[..., POMEGA] = 0.0
    return ctrv_move(out, dt_s)


def _ctrv_q(theta: float, dt_s: float, accel_var: float, yaw_accel_var: float) -> np.ndarray:
    """Process noise: white longitudinal acceleration and white yaw acceleration.

    Each drives a (position, rate) pair, (along-track, v) and (theta, omega),
    through the integrated continuous white-noise block, which is full rank.
    Along-track noise is mapped to world x-y by the heading; cross-track
    uncertainty enters through theta.
    """
    block = np.array([[dt_s**3 / 3, dt_s**2 / 2], [dt_s**2 / 2, dt_s]])
    u = np.array([math.cos(theta), math.sin(theta)])
    q = np.zeros((N_POLAR, N_POLAR))
    q[:2, :2] = accel_var * block[0, 0] * np.outer(u, u)
    q[:2, PV] = q[PV, :2] = accel_var * block[0, 1] * u
    q[PV, PV] = accel_var * block[1, 1]
    q[PTHETA:, PTHETA:] = yaw_accel_var * block
    # A hair of isotropic position noise keeps the x-y block full rank.
    q[:2, :2] += 1e-9 * np.eye(2)
    return q


def _polar_mean(sigmas: np.ndarray, wm: np.ndarray) -> np.ndarray:
    """Weighted mean with a circular mean for theta, taken around the central sigma point.

    Centring on sigma 0 (the prior mean) keeps theta unwrapped and continuous.
    """
    x = wm @ sigmas
    d = sigmas[:, PTHETA] - sigmas[0, PTHETA]
    x[PTHETA] = sigmas[0, PTHETA] + math.atan2(wm @ np.sin(d), wm @ np.cos(d))
    return x


def _polar_residual(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = np.subtract(a, b)
    d[..., PTHETA] = np.remainder(d[..., PTHETA] + np.pi, 2 * np.pi) - np.pi
    return d


def _polar_ut(
    sigmas: np.ndarray, wm: np.ndarray, wc: np.ndarray, q: np.ndarray, *_: object
) -> tuple[np.ndarray, np.ndarray]:
    """filterpy's ``unscented_transform`` for the polar state, vectorised, with the heading variance capped.

    filterpy loops in Python over sigma points whenever a custom residual is
    given; this is the same sum in one matrix product.

    The cap: once a heading sigma point lies more than pi from the mean, its
    wrapped residual no longer matches P, and the update can make P
    indefinite (seen after long unattended gaps and with stopped agents).
    Scaling theta's row and column is a congruence, so P stays PSD; a heading
    std of ~70 degrees already means "heading unknown".
    """
    x = _polar_mean(sigmas, wm)
    y = _polar_residual(sigmas, x)
    p = (y.T * wc) @ y + q
    if p[PTHETA, PTHETA] > _THETA_VAR_CAP:
        c = math.sqrt(_THETA_VAR_CAP / p[PTHETA, PTHETA])
        p[PTHETA, :] *= c
        p[:, PTHETA] *= c
    return x, 0.5 * (p + p.T)


def _hx(s: np.ndarray) -> np.ndarray:
    return s[:2]


def _hx_with_velocity(s: np.ndarray) -> np.ndarray:
    """A reading of position and world velocity ``v (cos theta, sin theta)``."""
    return np.array([s[PX], s[PY], s[PV] * math.cos(s[PTHETA]), s[PV] * math.sin(s[PTHETA])])


class _PolarUKFilter(UnscentedKalmanFilter):
    """filterpy's UKF whose predict uses :func:`_polar_ut`, also when the IMM calls ``predict(dt)``."""

    def predict(
        self, dt: float | None = None, UT: Callable | None = None, fx: Callable | None = None, **fx_args: object
    ) -> None:
        super().predict(dt, UT=_polar_ut if UT is None else UT, fx=fx, **fx_args)


def _sigma_points() -> MerweScaledSigmaPoints:
    # alpha=1, kappa=0 give a zero central mean weight and non-negative
    # covariance weights, so the unscented covariance is never indefinite
    # (the textbook alpha=1e-3 gives a huge negative central weight).
    # Sigma points are offsets added to the unwrapped mean: plain subtraction.
    return MerweScaledSigmaPoints(N_POLAR, alpha=1.0, beta=2.0, kappa=0.0)


class PolarUKF:
    """One UKF on ``[x, y, v, theta, omega]`` with a given motion model and its noise."""

    def __init__(
        self,
        move: Callable[[np.ndarray, float], np.ndarray],
        accel_std: float,
        yaw_accel_std: float,
        meas_var: float,
        vel_var: float,
        x0: np.ndarray,
        p0: np.ndarray,
    ):
        self.accel_var = accel_std**2
        self.yaw_accel_var = yaw_accel_std**2
        self.move = move
        ukf = _PolarUKFilter(
            dim_x=N_POLAR,
            dim_z=2,
            dt=0.1,
            hx=_hx,
            fx=move,
            points=_sigma_points(),
            x_mean_fn=_polar_mean,
            residual_x=_polar_residual,
        )
        ukf.x, ukf.P = x0.copy(), p0.copy()
        self.ukf = ukf
        self._r = {False: meas_var * np.eye(2), True: np.diag([meas_var, meas_var, vel_var, vel_var])}

    def set_reading(self, with_velocity: bool) -> None:
        """Make the next ``ukf.update`` (also via the IMM) fuse a position, or a position and velocity."""
        self.ukf.hx = _hx_with_velocity if with_velocity else _hx
        self.ukf.R = self._r[with_velocity]

    def set_noise(self, dt_s: float) -> None:
        """Set Q for a step of ``dt_s`` (before ``ukf.predict(dt_s)``, also via the IMM)."""
        self.ukf.Q = _ctrv_q(self.ukf.x[PTHETA], dt_s, self.accel_var, self.yaw_accel_var)

    def step(self, z: np.ndarray, dt_s: float) -> None:
        """Predict ``dt_s``, then fuse ``z``: a position (2,) or a position and velocity (4,)."""
        self.set_noise(dt_s)
        self.ukf.predict(dt_s)
        self.set_reading(len(z) == 4)
        self.ukf.update(z)
        self.ukf.P = 0.5 * (self.ukf.P + self.ukf.P.T)

    def rollout(self, h: int, step_s: float) -> tuple[np.ndarray, np.ndarray]:
        """``(h, 5)`` means and ``(h, 5, 5)`` covariances by repeated unscented transforms."""
        pts = self.ukf.points_fn
        x, p = self.ukf.x.copy(), self.ukf.P.copy()
        means, covs = np.empty((h, N_POLAR)), np.empty((h, N_POLAR, N_POLAR))
        for k in range(h):
            q = _ctrv_q(x[PTHETA], step_s, self.accel_var, self.yaw_accel_var)
            sig = self.move(pts.sigma_points(x, p), step_s)
            x, p = _polar_ut(sig, pts.Wm, pts.Wc, q)
            means[k], covs[k] = x, p
        return means, covs

    @property
    def nbytes(self) -> int:
        return int(self.ukf.x.nbytes + self.ukf.P.nbytes)


def _polar_from_cv(x4: np.ndarray, p4: np.ndarray, omega_std: float) -> tuple[np.ndarray, np.ndarray]:
    """Convert a CV estimate to ``[x, y, v, theta, omega=0]`` by linearising ``(vx, vy) -> (v, theta)``."""
    vx, vy = x4[2], x4[3]
    v = math.hypot(vx, vy)
    vj = max(v, _HEADING_SPEED_FLOOR_M_S)
    c, s = (vx / v, vy / v) if v > 0 else (1.0, 0.0)
    t = np.zeros((N_POLAR, 4))
    t[:2, :2] = np.eye(2)
    t[PV, 2:] = (c, s)
    t[PTHETA, 2:] = (-s / vj, c / vj)
    x5 = np.array([x4[0], x4[1], v, math.atan2(vy, vx), 0.0])
    p5 = t @ p4 @ t.T
    p5[POMEGA, POMEGA] = omega_std**2
    return x5, p5


def to_world_velocity(x5: np.ndarray) -> np.ndarray:
    return x5[PV] * np.array([math.cos(x5[PTHETA]), math.sin(x5[PTHETA])])


def world_velocity_cov(x5: np.ndarray, p5: np.ndarray) -> np.ndarray:
    """Covariance of ``v (cos theta, sin theta)``, linearised at ``x5``."""
    c, s = math.cos(x5[PTHETA]), math.sin(x5[PTHETA])
    j = np.array([[c, -x5[PV] * s], [s, x5[PV] * c]])
    return j @ p5[PV : PTHETA + 1, PV : PTHETA + 1] @ j.T


class WarmStartedPredictor:
    """Shared life cycle of the polar predictors: CV warm-up, then the polar filter(s)."""

    def __init__(
        self,
        meas_std_m: float,
        vel_std_m_s: float,
        warmup_updates: int,
        init_omega_std_rad_s: float,
        cv_accel_std_m_s2: float,
    ):
        warmup_updates = integer("warmup_updates", warmup_updates, 2)  # heading needs two positions
        self._meas_var = meas_var(meas_std_m)
        self._vel_var = meas_var(vel_std_m_s, "vel_std_m_s")
        self._warmup = int(warmup_updates)
        self._omega_std = check_nonnegative("init_omega_std_rad_s", init_omega_std_rad_s)
        self._cv = ConstantVelocityPredictor(meas_std_m, vel_std_m_s, accel_std_m_s2=cv_accel_std_m_s2)
        self._started = False

    def reset(self) -> None:
        self._cv.reset()
        self._started = False

    def update(self, position_xy: np.ndarray, elapsed_s: float, velocity_xy: np.ndarray | None = None) -> None:
        """Predict ``elapsed_s`` forward, then fuse the reading (the first call initialises)."""
        z, vel = reading(position_xy, velocity_xy)
        dt_s = check_positive("elapsed_s", elapsed_s)
        if self._started:
            self._step(z if vel is None else np.concatenate([z, vel]), dt_s)
            return
        self._cv.update(z, dt_s, velocity_xy)
        if self._cv.n_updates >= self._warmup:
            self._start(*_polar_from_cv(*self._cv.estimate, self._omega_std))
            self._started = True

    def predict(self, horizon_steps: int, step_s: float) -> Prediction:
        """Predicted positions and covariances; the filter is left untouched."""
        h, step_s = check_horizon(horizon_steps, step_s)
        if not self._started:
            return self._cv.predict(h, step_s)
        return self._rollout(h, step_s)

    @property
    def initialized(self) -> bool:
        return self._cv.initialized

    def filtered(self) -> tuple[np.ndarray, np.ndarray]:
        if not self._started:
            return self._cv.filtered()
        x = self._state()
        return x[:2].copy(), to_world_velocity(x)

    @property
    def state_nbytes(self) -> int:
        return self._polar_nbytes() if self._started else self._cv.state_nbytes

    def _state(self) -> np.ndarray:
        """The polar state ``[x, y, v, theta, omega]`` (subclasses)."""
        raise NotImplementedError

    # Implemented by the subclasses.
    def _start(self, x5: np.ndarray, p5: np.ndarray) -> None:
        raise NotImplementedError

    def _step(self, z: np.ndarray, dt_s: float) -> None:
        raise NotImplementedError

    def _rollout(self, h: int, step_s: float) -> Prediction:
        raise NotImplementedError

    def _polar_nbytes(self) -> int:
        raise NotImplementedError
