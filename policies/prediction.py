"""Trajectory prediction of a non-cooperative agent from noisy positions (DESIGN §4, steps 2-3).

Three filterpy predictors share one interface, :class:`Predictor`:

* :class:`ConstantVelocityPredictor`: a linear ``KalmanFilter`` on ``[x, y, vx, vy]``.
* :class:`UnicyclePredictor`: an ``UnscentedKalmanFilter`` on the CTRV (unicycle
  with constant speed and turn rate) state ``[x, y, v, theta, omega]``.
* :class:`IMMPredictor`: an ``IMMEstimator`` mixing a constant-velocity mode and
  a CTRV mode. ``IMMEstimator`` needs one state dimension for all its filters,
  so the constant-velocity mode is written in the 5-state CTRV space (speed and
  heading held, ``omega`` forced to 0) and both modes are UKFs.

Heading is kept *unwrapped* inside the filters: the sigma-point mean of theta
is a circular mean taken around the central sigma point, and residuals are
wrapped. Theta therefore never jumps by 2 pi, which is what makes the IMM's
plain linear mixing of states safe.

The polar filters cannot start from one position: heading is unknown until the
agent has been seen moving. They therefore warm up on the constant-velocity
Kalman filter (whose large initial velocity covariance makes its second update
a finite-difference velocity estimate) and switch to the polar state after
``warmup_updates`` measurements; until then they predict with that filter.

:func:`policies.radius.sigma_unseen` gives the risk to use when nothing is attended.

Defaults were tuned on a 10 m/s agent with 0.5 m noise at 10 Hz (see
``tests/test_prediction.py`` for measured errors): "imm" is as accurate as
"cv" on straight runs and follows turns; "ukf" follows turns best but pays
for its turn-rate noise on straight runs.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import IMMEstimator, KalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter

PREDICTOR_KINDS = ("cv", "ukf", "imm")
# A noiseless sensor (pos_noise_std = 0) would make the innovation covariance
# singular once P has converged; this floor keeps it invertible.
MIN_MEAS_STD_M = 1e-3
# Below this speed the heading of a finite-difference velocity is meaningless;
# the floor bounds the heading variance handed to the polar filters.
_HEADING_SPEED_FLOOR_M_S = 1.0
N_POLAR = 5
# Keeps every heading sigma point within pi of the mean: the Merwe points used
# here (alpha=1, kappa=0) sit sqrt(N_POLAR) standard deviations out.
_THETA_VAR_CAP = (0.9 * math.pi / math.sqrt(N_POLAR)) ** 2
PX, PY, PV, PTHETA, POMEGA = range(N_POLAR)


@dataclass(frozen=True, eq=False)
class Prediction:
    """Predicted positions of one agent at ``t + k*step_s``, ``k = 1..H`` (``t``: last update).

    The arrays are copied and made read-only, so a prediction can be shared
    between the players of the game without anyone changing it.
    """

    mean: np.ndarray  # (H, 2) m
    cov: np.ndarray  # (H, 2, 2) m^2
    velocity: np.ndarray  # (2,) m/s, world frame, at the last update

    def __post_init__(self) -> None:
        h = np.shape(self.mean)[0] if np.ndim(self.mean) == 2 else -1
        for name, shape in (("mean", (h, 2)), ("cov", (h, 2, 2)), ("velocity", (2,))):
            a = np.array(getattr(self, name), dtype=float)
            if a.shape != shape or h < 1:
                raise _bad(f"Prediction.{name}.shape", a.shape, "mean (H, 2), cov (H, 2, 2), velocity (2,) with H >= 1")
            a.flags.writeable = False
            object.__setattr__(self, name, a)

    @property
    def sigma_per_step(self) -> np.ndarray:
        """``sqrt(trace(cov_k))`` per knot, metres: the per-knot safety-distance inflation."""
        return np.sqrt(np.trace(self.cov, axis1=1, axis2=2))

    @property
    def sigma(self) -> float:
        """The horizon's worst knot, ``max_k sqrt(trace(cov_k))``, metres.

        The maximum (not the mean) so that a radius or margin sized with it
        covers every knot; covariance grows with k, so it is the last knot's.
        """
        return float(self.sigma_per_step.max())

    @property
    def nbytes(self) -> int:
        """Bytes of the arrays held, for the compute accounting of DESIGN §5."""
        return int(self.mean.nbytes + self.cov.nbytes + self.velocity.nbytes)


@runtime_checkable
class Predictor(Protocol):
    """What the policy needs from a predictor of one non-cooperative agent."""

    def reset(self) -> None: ...

    def update(self, position_xy: np.ndarray, elapsed_s: float, velocity_xy: np.ndarray | None = None) -> None:
        """Predict ``elapsed_s`` (> 0, time since the last update) forward, then fuse a position.

        The first call initialises; its ``elapsed_s`` is validated but unused.
        ``velocity_xy`` (the sensor's velocity reading) seeds the velocity at
        that first call, so one observation already predicts motion; later
        calls fuse positions only.
        """
        ...

    def predict(self, horizon_steps: int, step_s: float) -> Prediction:
        """Positions at ``k * step_s`` after the last update, ``k = 1..horizon_steps``; no mutation."""
        ...

    @property
    def initialized(self) -> bool: ...

    @property
    def state_nbytes(self) -> int: ...


# --- validation ----------------------------------------------------------------


def _bad(name: str, value: object, allowed: str) -> ValueError:
    return ValueError(f"{name} = {value!r} is invalid; allowed: {allowed}")


def _check_position(position_xy: np.ndarray, name: str = "position_xy") -> np.ndarray:
    z = np.asarray(position_xy, dtype=float)
    if z.shape != (2,) or not np.all(np.isfinite(z)):
        raise _bad(name, position_xy, "a finite array of shape (2,)")
    return z.copy()


def _check_positive(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise _bad(name, value, "a positive finite number")
    if not (math.isfinite(value) and value > 0):
        raise _bad(name, value, "a positive finite number")
    return float(value)


def _check_nonnegative(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise _bad(name, value, "a non-negative finite number")
    if not (math.isfinite(value) and value >= 0):
        raise _bad(name, value, "a non-negative finite number")
    return float(value)


def _check_horizon(horizon_steps: int, step_s: float) -> tuple[int, float]:
    if isinstance(horizon_steps, bool) or not isinstance(horizon_steps, (int, np.integer)) or horizon_steps < 1:
        raise _bad("horizon_steps", horizon_steps, "an integer >= 1")
    return int(horizon_steps), _check_positive("step_s", step_s)


def _meas_var(meas_std_m: float) -> float:
    return max(_check_nonnegative("meas_std_m", meas_std_m), MIN_MEAS_STD_M) ** 2


# --- constant velocity -----------------------------------------------------------


class ConstantVelocityPredictor:
    """Kalman filter on ``[x, y, vx, vy]`` with white-noise acceleration.

    The first measurement sets the position; velocity starts at zero with
    standard deviation ``init_speed_std_m_s`` per axis, so the second
    measurement effectively sets it by finite difference.
    """

    def __init__(
        self,
        meas_std_m: float = 0.5,
        accel_std_m_s2: float = 1.0,
        init_speed_std_m_s: float = 15.0,
        seeded_speed_std_m_s: float = 1.0,
    ):
        self._r = _meas_var(meas_std_m)
        self._seeded_vel_var = _check_positive("seeded_speed_std_m_s", seeded_speed_std_m_s) ** 2
        self._accel_var = _check_nonnegative("accel_std_m_s2", accel_std_m_s2) ** 2
        self._init_vel_var = _check_positive("init_speed_std_m_s", init_speed_std_m_s) ** 2
        self.reset()

    def reset(self) -> None:
        kf = KalmanFilter(dim_x=4, dim_z=2)
        kf.x = np.zeros(4)
        kf.H = np.eye(2, 4)
        kf.R = self._r * np.eye(2)
        self._kf = kf
        self._n_updates = 0

    def _transition(self, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        f = np.eye(4)
        f[0, 2] = f[1, 3] = dt_s
        # order_by_dim=False matches the [x, y, vx, vy] layout.
        q = Q_discrete_white_noise(dim=2, dt=dt_s, var=self._accel_var, block_size=2, order_by_dim=False)
        return f, q

    def update(self, position_xy: np.ndarray, elapsed_s: float, velocity_xy: np.ndarray | None = None) -> None:
        """Predict ``elapsed_s`` forward, then fuse the position (the first call initialises)."""
        z = _check_position(position_xy)
        dt_s = _check_positive("elapsed_s", elapsed_s)
        if self._n_updates == 0:
            if velocity_xy is None:
                vel, var = np.zeros(2), self._init_vel_var
            else:
                vel, var = _check_position(velocity_xy, "velocity_xy"), self._seeded_vel_var
            self._kf.x = np.array([z[0], z[1], vel[0], vel[1]])
            self._kf.P = np.diag([self._r, self._r, var, var])
        else:
            f, q = self._transition(dt_s)
            self._kf.predict(F=f, Q=q)
            self._kf.update(z)
        self._n_updates += 1

    def predict(self, horizon_steps: int, step_s: float) -> Prediction:
        """Roll the mean and covariance forward without touching the filter."""
        h, step_s = _check_horizon(horizon_steps, step_s)
        _require_initialized(self)
        f, q = self._transition(step_s)
        x, p = self._kf.x.copy(), self._kf.P.copy()
        means, covs = np.empty((h, 2)), np.empty((h, 2, 2))
        for k in range(h):
            x, p = f @ x, f @ p @ f.T + q
            means[k], covs[k] = x[:2], p[:2, :2]
        return Prediction(means, covs, self._kf.x[2:4])

    @property
    def n_updates(self) -> int:
        """Measurements fused since the last reset."""
        return self._n_updates

    @property
    def initialized(self) -> bool:
        return self._n_updates > 0

    @property
    def state_nbytes(self) -> int:
        return int(self._kf.x.nbytes + self._kf.P.nbytes) if self.initialized else 0


def _require_initialized(p: Predictor) -> None:
    if not p.initialized:
        raise RuntimeError("predict() called before any update(); feed at least one measurement first")


# --- CTRV machinery ---------------------------------------------------------------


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


class _PolarUKF:
    """One UKF on ``[x, y, v, theta, omega]`` with a given motion model and its noise."""

    def __init__(
        self,
        move: Callable[[np.ndarray, float], np.ndarray],
        accel_std: float,
        yaw_accel_std: float,
        meas_var: float,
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
        ukf.R = meas_var * np.eye(2)
        ukf.x, ukf.P = x0.copy(), p0.copy()
        self.ukf = ukf

    def set_noise(self, dt_s: float) -> None:
        """Set Q for a step of ``dt_s`` (before ``ukf.predict(dt_s)``, also via the IMM)."""
        self.ukf.Q = _ctrv_q(self.ukf.x[PTHETA], dt_s, self.accel_var, self.yaw_accel_var)

    def step(self, z: np.ndarray, dt_s: float) -> None:
        self.set_noise(dt_s)
        self.ukf.predict(dt_s)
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


def _to_world_velocity(x5: np.ndarray) -> np.ndarray:
    return x5[PV] * np.array([math.cos(x5[PTHETA]), math.sin(x5[PTHETA])])


class _WarmStartedPredictor:
    """Shared life cycle of the polar predictors: CV warm-up, then the polar filter(s)."""

    def __init__(self, meas_std_m: float, warmup_updates: int, init_omega_std_rad_s: float, cv_accel_std_m_s2: float):
        if isinstance(warmup_updates, bool) or not isinstance(warmup_updates, (int, np.integer)) or warmup_updates < 2:
            raise _bad("warmup_updates", warmup_updates, "an integer >= 2 (heading needs two positions)")
        self._meas_var = _meas_var(meas_std_m)
        self._warmup = int(warmup_updates)
        self._omega_std = _check_nonnegative("init_omega_std_rad_s", init_omega_std_rad_s)
        self._cv = ConstantVelocityPredictor(meas_std_m, accel_std_m_s2=cv_accel_std_m_s2)
        self._started = False

    def reset(self) -> None:
        self._cv.reset()
        self._started = False

    def update(self, position_xy: np.ndarray, elapsed_s: float, velocity_xy: np.ndarray | None = None) -> None:
        """Predict ``elapsed_s`` forward, then fuse the position (the first call initialises)."""
        z = _check_position(position_xy)
        dt_s = _check_positive("elapsed_s", elapsed_s)
        if self._started:
            self._step(z, dt_s)
            return
        self._cv.update(z, dt_s, velocity_xy)
        if self._cv.n_updates >= self._warmup:
            self._start(*_polar_from_cv(self._cv._kf.x, self._cv._kf.P, self._omega_std))
            self._started = True

    def predict(self, horizon_steps: int, step_s: float) -> Prediction:
        """Predicted positions and covariances; the filter is left untouched."""
        h, step_s = _check_horizon(horizon_steps, step_s)
        if not self._started:
            return self._cv.predict(h, step_s)
        return self._rollout(h, step_s)

    @property
    def initialized(self) -> bool:
        return self._cv.initialized

    @property
    def state_nbytes(self) -> int:
        return self._polar_nbytes() if self._started else self._cv.state_nbytes

    # Implemented by the subclasses.
    def _start(self, x5: np.ndarray, p5: np.ndarray) -> None:
        raise NotImplementedError

    def _step(self, z: np.ndarray, dt_s: float) -> None:
        raise NotImplementedError

    def _rollout(self, h: int, step_s: float) -> Prediction:
        raise NotImplementedError

    def _polar_nbytes(self) -> int:
        raise NotImplementedError


class UnicyclePredictor(_WarmStartedPredictor):
    """UKF on the CTRV model ``[x, y, v, theta, omega]``: follows turning agents.

    ``accel_std_m_s2`` and ``yaw_accel_std_rad_s2`` are the white-noise
    longitudinal and yaw accelerations that let speed and turn rate drift.
    """

    def __init__(
        self,
        meas_std_m: float = 0.5,
        accel_std_m_s2: float = 1.0,
        yaw_accel_std_rad_s2: float = 0.2,
        warmup_updates: int = 5,
        init_omega_std_rad_s: float = 0.5,
    ):
        super().__init__(meas_std_m, warmup_updates, init_omega_std_rad_s, accel_std_m_s2)
        self._accel_std = _check_nonnegative("accel_std_m_s2", accel_std_m_s2)
        self._yaw_std = _check_nonnegative("yaw_accel_std_rad_s2", yaw_accel_std_rad_s2)
        self._f: _PolarUKF | None = None

    def _start(self, x5: np.ndarray, p5: np.ndarray) -> None:
        self._f = _PolarUKF(ctrv_move, self._accel_std, self._yaw_std, self._meas_var, x5, p5)

    def _step(self, z: np.ndarray, dt_s: float) -> None:
        self._f.step(z, dt_s)

    def _rollout(self, h: int, step_s: float) -> Prediction:
        means, covs = self._f.rollout(h, step_s)
        return Prediction(means[:, :2], covs[:, :2, :2], _to_world_velocity(self._f.ukf.x))

    def _polar_nbytes(self) -> int:
        return self._f.nbytes


def _switch_matrix(rate_hz: float, dt_s: float) -> np.ndarray:
    """Exact transition matrix over ``dt_s`` of a symmetric two-mode Markov chain switching at ``rate_hz``.

    Deriving it from a rate (not a per-step probability) keeps the IMM right
    when the caller skips steps.
    """
    p = 0.5 * (1.0 - math.exp(-2.0 * rate_hz * dt_s))
    return np.array([[1.0 - p, p], [p, 1.0 - p]])


class IMMPredictor(_WarmStartedPredictor):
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
        cv_accel_std_m_s2: float = 0.5,
        cv_yaw_accel_std_rad_s2: float = 0.02,
        ctrv_accel_std_m_s2: float = 1.0,
        ctrv_yaw_accel_std_rad_s2: float = 0.3,
        switch_rate_hz: float = 0.1,
        warmup_updates: int = 5,
        init_omega_std_rad_s: float = 0.5,
    ):
        super().__init__(meas_std_m, warmup_updates, init_omega_std_rad_s, ctrv_accel_std_m_s2)
        self._noise = {
            "cv": (
                _check_nonnegative("cv_accel_std_m_s2", cv_accel_std_m_s2),
                _check_nonnegative("cv_yaw_accel_std_rad_s2", cv_yaw_accel_std_rad_s2),
            ),
            "ctrv": (
                _check_nonnegative("ctrv_accel_std_m_s2", ctrv_accel_std_m_s2),
                _check_nonnegative("ctrv_yaw_accel_std_rad_s2", ctrv_yaw_accel_std_rad_s2),
            ),
        }
        self._rate = _check_nonnegative("switch_rate_hz", switch_rate_hz)
        self._modes: list[_PolarUKF] = []
        self._imm: IMMEstimator | None = None

    def _start(self, x5: np.ndarray, p5: np.ndarray) -> None:
        self._modes = [
            _PolarUKF(cv_move, *self._noise["cv"], self._meas_var, x5, p5),
            _PolarUKF(ctrv_move, *self._noise["ctrv"], self._meas_var, x5, p5),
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
        vel = self._imm.mu @ np.stack([_to_world_velocity(m.ukf.x) for m in self._modes])
        return Prediction(means, covs, vel)

    @property
    def mode_probabilities(self) -> np.ndarray:
        """``[P(cv), P(ctrv)]``; uniform before the polar filters start."""
        return self._imm.mu.copy() if self._started else np.array([0.5, 0.5])

    def _polar_nbytes(self) -> int:
        return sum(m.nbytes for m in self._modes) + int(self._imm.mu.nbytes)


_KINDS: dict[str, type] = {"cv": ConstantVelocityPredictor, "ukf": UnicyclePredictor, "imm": IMMPredictor}


def make_predictor(kind: str, meas_std_m: float = 0.5, **kw: float) -> Predictor:
    """Build a predictor by name: ``"cv"``, ``"ukf"`` or ``"imm"``; ``kw`` go to its constructor.

    ``meas_std_m`` is the sensor's position noise; 0 is allowed and floored at
    ``MIN_MEAS_STD_M``.
    """
    if kind not in _KINDS:
        raise ValueError(f"kind = {kind!r} is invalid; allowed: one of {list(PREDICTOR_KINDS)}")
    known = set(inspect.signature(_KINDS[kind]).parameters) - {"meas_std_m"}
    unknown = sorted(set(kw) - known)
    if unknown:
        raise ValueError(f"{kind!r} predictor parameter(s) {unknown} are unknown; allowed: {sorted(known)}")
    return _KINDS[kind](meas_std_m=meas_std_m, **kw)
